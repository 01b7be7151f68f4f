"""Pictures of a run: PyVista (off-screen) for the 3D fibre views, matplotlib for the section and the time series.

    section   a cross-section of the velocity magnitude with in-plane vectors and the spheres it cuts (the paper's
              Figure 3), in the x-z plane through the particles' mean y; axes, vectors and colour bar in lattice units
    fibres    side views of the spheres and fibres, along y and along z (Figure 4): every sphere's rods, from its
              centre to its joints in its current orientation, and the joints, drawn through semi-transparent
              spheres, so that a bend at a ball joint shows even where the centres stay in line
    series    the fibre-averaged joint angle psi-bar(t) with psi_max marked, from fibres.csv (Figure 5)

What the fibre views read from a snapshot's particles (warpfibre.apps.runner.write_snapshot): positions (N, 3) and
radius (N,); for fibres rod_plus and rod_minus (N, 3), the world-frame rods from each centre to its joint, zero
where there is none, fibre_start and fibre_length (F,), and joint_angle (J,) psi in radians. Snapshots written
before the rods were stored draw the spheres alone and say so in the picture.

VTK crashes (rather than raising) on a machine without any OpenGL library, so `rendering_works()` probes it in
a subprocess first; `warpfibre run` and `warpfibre render` say so plainly when it fails.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from .snapshots import list_snapshots, read_snapshot

SPHERE_COLOUR = (0.85, 0.2, 0.15)
OUTLINE_COLOUR = (0.0, 0.0, 0.0)
ROD_COLOUR = (0.1, 0.3, 0.95)  # blue: apart from the red spheres and the black outline, for eye and pixel tests
JOINT_COLOUR = (1.0, 0.7, 0.0)  # amber
FIBRE_SPHERE_OPACITY = 0.3  # low enough that the rods inside the spheres show through
WALL_COLOUR = (0.6, 0.6, 0.6)  # grey slabs just outside the domain outline
WALL_THICKNESS = 1.0  # lattice spacings: drawn, not simulated (the half-way walls have none)
WALL_GAP = 0.3  # lattice spacings between the outline and a wall's slab, so that the outline stays in sight

_PROBE = """
import pyvista as pv
p = pv.Plotter(off_screen=True, window_size=(32, 32))
p.add_mesh(pv.Sphere())
p.screenshot(None)
"""


def rendering_works(timeout: float = 60.0) -> tuple[bool, str]:
    """Whether off-screen PyVista rendering works here, probed in a subprocess; (ok, reason)."""
    try:
        result = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, "the off-screen renderer did not answer within a minute"
    if result.returncode == 0:
        return True, ""
    if result.returncode < 0 or result.returncode == 139:
        return False, ("VTK crashed while opening an off-screen OpenGL context (no OpenGL library?). On Debian "
                       "`apt-get install libegl1 libgl1-mesa-dri` is enough")
    tail = (result.stderr.strip().splitlines() or ["no message"])[-1]
    return False, f"off-screen rendering failed: {tail}"


def _pyvista():
    """pyvista, with VTK's own log on stderr limited to errors: without a display VTK warns "bad X server
    connection" on every off-screen window it opens, and then renders off-screen all the same."""
    from vtkmodules.vtkCommonCore import vtkLogger

    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    import pyvista

    return pyvista


def _latest_snapshot(path: Path) -> Path:
    path = Path(path)
    if path.is_file():
        return path
    found = list_snapshots(path / "snapshots") or list_snapshots(path)
    if not found:
        raise FileNotFoundError(f"{path}: no snapshot files (snapshot_*.h5) in it or in its snapshots/ folder")
    return found[-1]


def _spheres(snapshot: dict) -> tuple[np.ndarray, np.ndarray]:
    particles = snapshot.get("particles") or {}
    if "positions" not in particles:
        return np.empty((0, 3)), np.empty(0)
    return np.asarray(particles["positions"], float), np.asarray(particles["radius"], float)


def _outline(plotter, pv, shape) -> None:
    box = pv.Box(bounds=(-0.5, shape[0] - 0.5, -0.5, shape[1] - 0.5, -0.5, shape[2] - 0.5))
    plotter.add_mesh(box.outline(), color=OUTLINE_COLOUR, line_width=2)


def wall_axes_of(snapshot: dict) -> tuple[int, ...]:
    """The wall axes of the scene a snapshot was written from (its scene attribute's domain.walls); () if none."""
    walls = ((snapshot.get("attributes") or {}).get("scene") or {}).get("domain", {}).get("walls", "none")
    return () if walls == "none" else tuple("xyz".index(c) for c in walls)


def _walls(plotter, pv, shape, axes: tuple[int, ...], view_axis: int) -> None:
    """Each wall as a grey slab just outside its face of the domain, for the walls seen edge-on from along view_axis
    (a wall seen face-on would hide the domain)."""
    for axis in axes:
        if axis == view_axis:
            continue
        for face in (-0.5, shape[axis] - 0.5):
            bounds = [-0.5, shape[0] - 0.5, -0.5, shape[1] - 0.5, -0.5, shape[2] - 0.5]
            out = -1.0 if face < 0 else 1.0
            bounds[2 * axis:2 * axis + 2] = sorted((face + out * WALL_GAP, face + out * (WALL_GAP + WALL_THICKNESS)))
            plotter.add_mesh(pv.Box(bounds=bounds), color=WALL_COLOUR, lighting=False)


def fibre_geometry(snapshot: dict) -> dict[str, np.ndarray] | None:
    """The rods and joints of a snapshot's fibres, in lattice units; None where the snapshot holds no rods
    (no fibres, or written before rod_plus and rod_minus were stored).

    Returns:
        rods (M, 2, 3): each rod from its sphere's centre to its end, one row per non-zero rod_plus or rod_minus;
        joints (J, 3): each joint at the midpoint of the two rod ends that meet there (they coincide up to the
        joint's position error), fibre by fibre, as joint_angle lists them;
        fibre_sphere (N,): True for the spheres that have a rod.
    """
    particles = snapshot.get("particles") or {}
    if "rod_plus" not in particles or "rod_minus" not in particles or "positions" not in particles:
        return None
    x = np.asarray(particles["positions"], float)
    plus, minus = np.asarray(particles["rod_plus"], float), np.asarray(particles["rod_minus"], float)
    has_plus, has_minus = np.linalg.norm(plus, axis=1) > 0, np.linalg.norm(minus, axis=1) > 0
    rods = np.concatenate([np.stack([x[has_plus], x[has_plus] + plus[has_plus]], axis=1),
                           np.stack([x[has_minus], x[has_minus] + minus[has_minus]], axis=1)])
    if "fibre_start" in particles and "fibre_length" in particles:
        # the first sphere of every joint: start .. start + length - 2 of each fibre
        first = np.concatenate([np.zeros(0, int)] + [np.arange(s, s + n - 1, dtype=int) for s, n in
                                zip(particles["fibre_start"], particles["fibre_length"], strict=True)])
        joints = 0.5 * (x[first] + plus[first] + x[first + 1] + minus[first + 1])
    else:  # rods without the fibre table: mark every rod end
        joints = rods[:, 1]
    return {"rods": rods, "joints": joints, "fibre_sphere": has_plus | has_minus}


def sphere_colours(snapshot: dict) -> list[tuple[float, float, float]]:
    """A colour per sphere: SPHERE_COLOUR for all where the snapshot holds one fibre or none; with several fibres
    (a suspension) each fibre's spheres in its own colour of a qualitative map (tab20, cycling), free spheres red."""
    particles = snapshot.get("particles") or {}
    count = len(np.asarray(particles.get("positions", np.empty((0, 3)))))
    colours = [SPHERE_COLOUR] * count
    starts, lengths = particles.get("fibre_start"), particles.get("fibre_length")
    if starts is None or lengths is None or sum(1 for n in lengths if n > 1) < 2:
        return colours
    from matplotlib import colormaps

    palette = colormaps["tab20"]
    for f, (start, length) in enumerate(zip(starts, lengths, strict=True)):
        if length > 1:
            colour = tuple(float(c) for c in palette(f % 20)[:3])
            colours[int(start):int(start) + int(length)] = [colour] * int(length)
    return colours


def _fibre_notes(snapshot: dict, geometry: dict | None) -> tuple[str, str]:
    """The lines under the two views: what the colours are (left), the joint angles the snapshot records (right)."""
    particles = snapshot.get("particles") or {}
    if geometry is None:
        if "fibre_start" in particles:
            return "spheres only: this snapshot holds no rods (an older one)", ""
        return "", ""
    psi = np.degrees(np.asarray(particles.get("joint_angle", []), float))
    psi = psi[np.isfinite(psi)]
    angles = f"joint angle psi: mean {psi.mean():.1f} deg, largest {psi.max():.1f} deg" if len(psi) else ""
    return "blue: rods, from each centre to its joints; amber: joints", angles


def render_fibres(snapshot: dict, out: Path, window: tuple[int, int] = (1200, 600)) -> Path:
    """Side views of the spheres and fibres (along y, left; along z, right), parallel projection, domain outlined,
    the walls seen edge-on as grey slabs outside it.

    Fibres are drawn with their rods (lines from every sphere's centre to its joints) and joints (dots) inside
    semi-transparent spheres: the bend psi is the angle between neighbouring rods, which the spheres alone hide.
    Spheres without rods (free spheres, or a snapshot without rods) stay opaque. With several fibres each fibre's
    spheres take a colour of their own (sphere_colours).
    """
    pv = _pyvista()

    centres, radii = _spheres(snapshot)
    geometry = fibre_geometry(snapshot)
    see_through = geometry["fibre_sphere"] if geometry is not None else np.zeros(len(centres), bool)
    notes = _fibre_notes(snapshot, geometry)
    shape = snapshot["grid_shape"]
    plotter = pv.Plotter(off_screen=True, shape=(1, 2), window_size=window)
    walls = wall_axes_of(snapshot)
    colours = sphere_colours(snapshot)
    for column, (view, title, along) in enumerate((("xz", "side view along y", 1), ("xy", "top view along z", 2))):
        plotter.subplot(0, column)
        _outline(plotter, pv, shape)
        _walls(plotter, pv, shape, walls, along)
        if geometry is not None and len(geometry["rods"]):
            rods = geometry["rods"]
            lines = np.column_stack([np.full(len(rods), 2), 2 * np.arange(len(rods)), 2 * np.arange(len(rods)) + 1])
            # unlit lines of a fixed pixel width: one flat colour at any zoom
            plotter.add_mesh(pv.PolyData(rods.reshape(-1, 3), lines=lines.ravel()), color=ROD_COLOUR,
                             line_width=4, lighting=False)
        if geometry is not None and len(geometry["joints"]):
            dot = pv.Sphere(radius=0.2 * float(np.median(radii)), theta_resolution=16, phi_resolution=16)
            dots = pv.PolyData(geometry["joints"]).glyph(geom=dot, scale=False, orient=False)
            plotter.add_mesh(dots, color=JOINT_COLOUR, lighting=False)
        for c, r, clear, colour in zip(centres, radii, see_through, colours, strict=True):
            plotter.add_mesh(pv.Sphere(radius=r, center=c, theta_resolution=32, phi_resolution=32),
                             color=colour, smooth_shading=True,
                             opacity=FIBRE_SPHERE_OPACITY if clear else 1.0)
        plotter.add_text(f"{title}, step {snapshot['step']}", font_size=10, color="black")
        if notes[column]:
            # at a pixel position: a corner annotation ("lower_left") would shrink a long line to fit
            plotter.add_text(notes[column], position=(6, 6), font_size=9, color="black")
        plotter.camera_position = view
        plotter.enable_parallel_projection()
        plotter.reset_camera()
    plotter.set_background("white")
    plotter.screenshot(str(out))
    plotter.close()
    return out


def _plane(snapshot: dict, y: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The velocity (nx', nz', 3) in the x-z plane at height y, linear between the two nearest node planes, and the
    node coordinates x (nx',) and z (nz',), lattice units."""
    velocity = np.asarray(snapshot["velocity"], float)
    origin = np.asarray(snapshot.get("origin", (0.0, 0.0, 0.0)), float)
    spacing = np.asarray(snapshot.get("spacing", (1.0, 1.0, 1.0)), float)
    ny = velocity.shape[1]
    node = float(np.clip((y - origin[1]) / spacing[1], 0.0, ny - 1))
    below = min(int(np.floor(node)), ny - 1)
    above = min(below + 1, ny - 1)
    weight = node - below
    plane = (1.0 - weight) * velocity[:, below] + weight * velocity[:, above]
    x = origin[0] + spacing[0] * np.arange(velocity.shape[0])
    z = origin[2] + spacing[2] * np.arange(velocity.shape[2])
    return plane, x, z


def render_section(snapshot: dict, out: Path, arrows_across: int = 16, arrow_fraction: float = 0.06) -> Path:
    """The velocity in the x-z plane through the particles' mean y (matplotlib): the speed |u| in colour, the
    in-plane velocity (u_x, u_z) as arrows, the circles where the plane cuts the spheres; lattice units throughout.

    Args:
        arrows_across: about this many arrows along the longer side of the plane.
        arrow_fraction: the longest arrow (the largest in-plane speed among the nodes drawn) is this fraction of
            the plane's longer side long, the others in proportion; the picture states the scale.
    """
    from matplotlib.patches import Circle
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    from .output import pyplot

    plt = pyplot()
    if plt is None:
        raise RuntimeError("a cross-section needs matplotlib")
    if "velocity" not in snapshot:
        raise ValueError("a cross-section needs a full or subsampled snapshot (output.snapshot_fields)")
    centres, radii = _spheres(snapshot)
    shape = snapshot["grid_shape"]
    y = float(centres[:, 1].mean()) if len(centres) else (shape[1] - 1) / 2
    plane, x, z = _plane(snapshot, y)
    speed = np.linalg.norm(plane, axis=-1)
    dx, dz = (x[1] - x[0] if len(x) > 1 else 1.0), (z[1] - z[0] if len(z) > 1 else 1.0)
    extent = (x[0] - dx / 2, x[-1] + dx / 2, z[0] - dz / 2, z[-1] + dz / 2)
    side = max(extent[1] - extent[0], extent[3] - extent[2])

    fig, ax = plt.subplots(figsize=(9.0, 5.8))
    image = ax.imshow(speed.T, origin="lower", extent=extent, cmap="viridis", interpolation="nearest")
    # a colour bar as tall as the (equal-aspect) plane
    bar = make_axes_locatable(ax).append_axes("right", size="3%", pad=0.15)
    fig.colorbar(image, cax=bar, label="speed |u| (lattice units: spacings per time step)")
    for c, r in zip(centres, radii, strict=True):
        cut = r * r - (c[1] - y) ** 2
        if cut > 0:  # the circle where the plane cuts the sphere
            ax.add_patch(Circle((c[0], c[2]), float(np.sqrt(cut)), facecolor=SPHERE_COLOUR, edgecolor="black",
                                linewidth=0.6, zorder=2))
    # arrows on every stride-th node, offset by half a stride so that none sits on the box's edge
    stride = max(1, round(max(len(x), len(z)) / arrows_across))
    pick_x, pick_z = slice(stride // 2, None, stride), slice(stride // 2, None, stride)
    ux, uz = plane[pick_x, pick_z, 0], plane[pick_x, pick_z, 2]
    largest = float(np.hypot(ux, uz).max()) if ux.size else 0.0
    if largest > 0:
        length = arrow_fraction * side  # lattice units
        grid_x, grid_z = np.meshgrid(x[pick_x], z[pick_z], indexing="ij")
        arrows = ax.quiver(grid_x, grid_z, ux, uz, angles="xy", scale_units="xy", scale=largest / length,
                           color="white", edgecolor="black", linewidth=0.4, width=0.003, zorder=3)
        ax.quiverkey(arrows, 0.93, -0.1, largest, f"{largest:.3g} (the largest)", labelpos="W", coordinates="axes",
                     fontproperties={"size": 8})
        scale_note = (f"arrows: in-plane velocity (u_x, u_z), the largest ({largest:.3g}) drawn {length:.3g} "
                      "lattice units long")
    else:
        scale_note = "no in-plane flow in this plane (no arrows)"
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (lattice units)")
    ax.set_ylabel("z (lattice units)")
    ax.set_title(f"velocity in the x-z plane y = {y:.1f}, step {snapshot['step']}\n{scale_note}", fontsize=9,
                 loc="left")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_series(run: Path, out: Path) -> Path | None:
    """psi-bar(t) of every fibre with psi_max marked (Figure 5), from run/fibres.csv; None without fibres."""
    table = Path(run) / "fibres.csv"
    if not table.exists():
        return None
    from .output import pyplot

    plt = pyplot()
    if plt is None:
        return None
    data = np.genfromtxt(table, delimiter=",", names=True)
    data = np.atleast_1d(data)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for f in np.unique(data["fibre"]):
        rows = data[data["fibre"] == f]
        ax.plot(rows["step"], rows["psi_mean_deg"], label=f"fibre {int(f)}")
    ax.axhline(float(data["psi_max_deg"][0]), color="k", ls="--", lw=1, label="psi_max")
    ax.set_xlabel("time step")
    ax.set_ylabel("psi-bar (degrees)")
    if ax.get_legend_handles_labels()[0]:  # matplotlib warns on stderr about a legend of nothing
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def render(path: str | Path, out: str | Path | None = None, kinds: tuple[str, ...] = ("section", "fibres", "series"),
           say=print) -> list[Path]:
    """Render a snapshot file or the latest snapshot of a run folder; returns the PNGs written."""
    path = Path(path)
    snapshot_path = _latest_snapshot(path)
    run = path if path.is_dir() else snapshot_path.parent.parent
    base = Path(out) if out else run / "render"
    named = base.suffix.lower() == ".png"  # --out NAME.png: NAME-section.png, ...
    if named:
        stem, folder = base.stem, base.parent
    else:
        stem, folder = snapshot_path.stem, base
    try:
        snapshot = read_snapshot(snapshot_path)
    except (OSError, KeyError, ValueError):
        raise ValueError(f"{snapshot_path} is not a warpfibre snapshot (a snapshot_*.h5 file of a run's snapshots/ "
                         "folder, or give the run folder)") from None
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    if "section" in kinds and "velocity" in snapshot:
        written.append(render_section(snapshot, folder / f"{stem}-section.png"))
    if "fibres" in kinds and len(_spheres(snapshot)[0]):
        written.append(render_fibres(snapshot, folder / f"{stem}-fibres.png"))
    if "series" in kinds:
        series = plot_series(run, folder / (f"{stem}-series.png" if named else "psi-series.png"))
        if series:
            written.append(series)
    for p in written:
        say(f"wrote {p}")
    return written
