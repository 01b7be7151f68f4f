"""Which scenes can run together as one batched simulation, and how many at a time.

A batch puts B scenes side by side on one device (DESIGN.md principle 5): one set of kernel launches per step,
the populations of scene b at x in [b nx, (b + 1) nx), every sphere and fibre carrying its scene index, the joint
solve over all fibres of all scenes at once. That works when the scenes share their *structure* (what sizes the
arrays and picks the compiled kernels) and differ only in *run-time numbers*, which live in per-scene or
per-fibre arrays:

    run-time      fluid (tau, viscosity, collision, magic, body force; not its storage), wall velocities, shear,
                  flow, turbulence targets and controller, the initial fields (kind, seed, amplitude, checkpoint
                  file), sphere and fibre positions and directions, joint type, bending stiffness, rod ratio,
                  run.seed, the name
    structure     everything else: the lattice, the walls, fluid.storage, the [spheres] section, each fibre table's
                  count, sphere count and solver options (substeps, baumgarte, projection), the contact parameters,
                  run length and output cadences (each turbulence scene projects its sound waves out at its own
                  interval)

The particle sub-step count is structural too (the fibre kernel runs one count for all fibres), but it follows
from the bending stiffness, so a stiffness sweep would split into one group per scene. harmonise_substeps gives
every scene of a group the group's largest count instead (more sub-steps only cost time; they change the result
by the sub-step error, and the scene then records the count it ran with, so a solo run of the recorded scene
reproduces it to round-off). The adaptive contact sub-steps are not structural: each lattice step, every scene
plans its own count from its own pairs (inside kernels.particle_block, one schedule entry per scene), so a scene
whose fibre touches itself does not drag its batch partners through the repulsion's sub-steps.
"""

from __future__ import annotations

import dataclasses
import json
import math

from .scene import Scene, SceneError

#: Keys of scene sections that per-scene arrays carry (section -> keys; "*": the whole section).
RUN_TIME_KEYS = {
    "scene": "*",
    "fluid": "*",
    "walls": "*",
    "flow": "*",
    "shear": "*",
    "initial": "*",
    "turbulence": ("scheme", "rms_velocity", "radius_over_eta", "reynolds_rms", "length", "dissipation", "hold",
                   "controller_time"),
    "spheres": ("positions",),
    "fibres": ("rod_ratio", "joints", "bending_stiffness", "stiffness_star", "reference_velocity", "positions",
               "directions", "bend_angle", "bend_axis"),
    "run": ("seed",),
}
#: Bytes per lattice node of one scene on the device besides its populations: the force field (vec3), density
#: (float32) and velocity (vec3), and 8 more for the IB boxes, reductions and host-side staging.
FIELD_BYTES_PER_NODE = 12 + 4 + 12 + 8
#: Bytes of one stored population by fluid.storage (warpfibre.kernels.storage.BYTES_PER_POPULATION).
BYTES_PER_POPULATION = {"fp32": 4, "fp16s": 2, "fp16c": 2}
#: Bytes per lattice node of one float32 scene: two population buffers (2 x 19 float32) and the fields.
BYTES_PER_NODE = 2 * 19 * BYTES_PER_POPULATION["fp32"] + FIELD_BYTES_PER_NODE
#: Bytes per lattice node more with spheres that iterate the multi-direct forcing (spheres.iterations > 1): the
#: second force field (vec3 float32) the iterations alternate with.
AUX_FIELD_BYTES_PER_NODE = 12
#: Bytes per sphere, rounded up: about forty float64 vectors, quaternions and matrices (state, loads, internal
#: momenta, couplings), the contacts' cells and partner lists, the fibre joints.
BYTES_PER_SPHERE = 2048
#: Bytes per marker: position, force, increment and direction (vec3 float32 each), density, volume and sphere index
#: (4 bytes each); and per marker and stencil node the pre-IB moments (u, rho) as a vec4 float32.
BYTES_PER_MARKER = 4 * 12 + 3 * 4
BYTES_PER_STENCIL_NODE = 16
#: Stencil nodes per axis of each delta kernel (warpfibre.kernels.ibm.stencil_width).
STENCIL_WIDTH = {"roma": 3, "peskin": 4}
#: Fraction of the free device memory a batch may take, and a single scene too: the rest is left to what the
#: estimate does not count (Warp's own allocations, the host copies of fields for snapshots and checkpoints, which on
#: the CPU device share the same memory).
MEMORY_FRACTION = 0.8


def structure_key(scene: Scene, derived, substeps: bool = True) -> str:
    """What must agree for two scenes to share a batch, as a canonical JSON string (equal strings: batchable).
    substeps=False leaves the particle sub-step count out (scenes that harmonise_substeps can bring together)."""
    data = scene.to_dict()
    sections = [s for s in ("flow", "shear", "turbulence", "spheres", "contacts") if s in data]
    for section, keys in RUN_TIME_KEYS.items():
        if section not in data:
            continue
        if keys == "*":
            data.pop(section)
            continue
        tables = data[section] if isinstance(data[section], list) else [data[section]]
        for table in tables:
            for k in keys:
                table.pop(k, None)
    data["has_sections"] = sections
    data["wall_axes"] = list(derived.fluid.wall_axes)
    data["storage"] = derived.fluid.storage  # [fluid] is run-time but for this: the kernels compile for it
    if substeps:
        data["substeps"] = [derived.quiet_substeps, derived.substeps]
    for table in data.get("fibres", []):
        table.pop("substeps", None)  # the derived count above is what runs
    data["contacts"] = dataclasses.asdict(derived.contacts) if derived.contacts is not None else None
    return json.dumps(data, sort_keys=True, default=str)


def differences(a: Scene, da, b: Scene, db) -> list[str]:
    """The structural keys in which two scenes differ (for the message when they cannot share a batch)."""
    ka, kb = json.loads(structure_key(a, da)), json.loads(structure_key(b, db))

    def walk(x, y, path):
        if isinstance(x, dict) and isinstance(y, dict):
            out = []
            for k in sorted(set(x) | set(y)):
                out += walk(x.get(k), y.get(k), f"{path}.{k}" if path else k)
            return out
        if isinstance(x, list) and isinstance(y, list) and len(x) == len(y) and x and isinstance(x[0], dict):
            return [d for i, (u, v) in enumerate(zip(x, y, strict=True)) for d in walk(u, v, f"{path}[{i}]")]
        return [] if x == y else [f"{path} ({x!r} against {y!r})"]

    return walk(ka, kb, "")


def check_batchable(scenes: list[Scene], deriveds: list) -> None:
    """Raise ValueError naming the first structural difference if the scenes cannot share one batch."""
    first = structure_key(scenes[0], deriveds[0])
    for scene, derived in zip(scenes[1:], deriveds[1:], strict=True):
        if structure_key(scene, derived) != first:
            diff = differences(scenes[0], deriveds[0], scene, derived)
            raise ValueError(f"scenes {scenes[0].scene.name!r} and {scene.scene.name!r} differ in structure and cannot "
                             f"share a batch: {'; '.join(diff[:4])}")


def harmonise_substeps(scenes: list[Scene]) -> list[Scene]:
    """The scenes with every fibre table's sub-step count set to the largest any of them derives (see the module
    docstring); scenes without fibres are returned as they are."""
    from .derive import derive

    counts = [derive(s).quiet_substeps for s in scenes if s.fibres]  # the fibres' own (the contacts' agree)
    if not counts or len(set(counts)) == 1:
        return list(scenes)
    most = max(counts)
    return [dataclasses.replace(s, fibres=tuple(dataclasses.replace(f, substeps=most) for f in s.fibres))
            if s.fibres else s for s in scenes]


def lattice_bytes_per_node(scene: Scene) -> int:
    """Device memory per lattice node of a scene, bytes: two population buffers as fluid.storage stores them, the
    fields (FIELD_BYTES_PER_NODE), and the second force field of iterated multi-direct forcing where the scene has
    spheres."""
    from .scene import Spheres

    particles = scene.spheres is not None or bool(scene.fibres)
    iterated = particles and (scene.spheres or Spheres()).iterations > 1
    populations = 2 * 19 * BYTES_PER_POPULATION[scene.fluid.storage]
    return populations + FIELD_BYTES_PER_NODE + (AUX_FIELD_BYTES_PER_NODE if iterated else 0)


def sphere_count(scene: Scene) -> int:
    """Spheres of a scene: those of every fibre, and those of [spheres] (listed, or spheres.count when arranged)."""
    count = sum(f.count * f.spheres for f in scene.fibres)
    if scene.spheres is not None:
        spec = scene.spheres
        count += len(spec.positions) if spec.arrangement == "positions" else spec.count
    return count


def particle_bytes(scene: Scene) -> int:
    """Device memory of a scene's spheres and their surface markers, bytes (an estimate that errs high)."""
    from .markers import marker_count
    from .scene import Spheres

    count = sphere_count(scene)
    if not count:
        return 0
    spec = scene.spheres or Spheres()  # fibre spheres take their properties from [spheres]
    markers = marker_count(spec)
    per_marker = BYTES_PER_MARKER + BYTES_PER_STENCIL_NODE * STENCIL_WIDTH[spec.delta] ** 3
    return count * (BYTES_PER_SPHERE + markers * per_marker)


def scene_bytes(scene: Scene) -> int:
    """Device memory one scene of a batch takes, bytes: its lattice and its particles (an estimate that errs
    high)."""
    return scene.node_count * lattice_bytes_per_node(scene) + particle_bytes(scene)


def _largest_sphere_key(scene: Scene) -> tuple[str, int, int]:
    """The key that places most of a scene's spheres, its value and the spheres it places: spheres.count (lattice,
    random), spheres.positions (the number listed) or a fibre table's count."""
    options = []
    if scene.spheres is not None:
        spec = scene.spheres
        listed = spec.arrangement == "positions"
        count = len(spec.positions) if listed else spec.count
        options.append(("spheres.positions" if listed else "spheres.count", count, count))
    for index, spec in enumerate(scene.fibres):
        name = "fibres" if len(scene.fibres) == 1 else f"fibres[{index}]"
        options.append((f"{name}.count", spec.count, spec.count * spec.spheres))
    return max(options, key=lambda option: option[2])


def _gib(count: float) -> str:
    """Bytes in GiB, or TiB past 1024 GiB, for messages."""
    return f"{count / 2**30:.3g} GiB" if count < 2**40 else f"{count / 2**40:.3g} TiB"


def check_memory(scene: Scene, device: str, free: int | None = None) -> None:
    """Refuse, before anything is allocated, a scene whose estimated memory (scene_bytes) exceeds MEMORY_FRACTION of
    what the device has free (free: bytes, default warpfibre.runtime.free_memory; the host's available memory on
    the CPU). The SceneError names domain.shape with the largest lattice that fits beside the particles (nodes, and
    the shape scaled down alike on every axis), or the particle count where the particles alone do not fit."""
    from ..runtime import free_memory

    free = free_memory(device) if free is None else free
    room, need = MEMORY_FRACTION * free, scene_bytes(scene)
    if need <= room:
        return
    per_node, particles = lattice_bytes_per_node(scene), particle_bytes(scene)
    have = f"{int(100 * MEMORY_FRACTION)} % of the {_gib(free)} free on {device}" + (
        " (the host's available memory)" if device == "cpu" else "")
    if particles > room / 2:  # the particles take most of it: name the count that placed most of them
        key, value, _ = _largest_sphere_key(scene)
        fit = int(value * (room / 2) / particles)
        raise SceneError(scene.source, key, value, f"must fit the device memory: {sphere_count(scene)} spheres with "
                         f"their markers need about {_gib(particles)} and the lattice {_gib(need - particles)}, over "
                         f"{have}; at most about {fit} fit in half of it (the other half for the lattice)")
    nodes = int((room - particles) / per_node)
    shape = list(scene.domain.shape)
    scale = (nodes / scene.node_count) ** (1.0 / 3.0)
    smaller = [max(1, int(n * scale)) for n in shape]
    cube = int(nodes ** (1.0 / 3.0))
    raise SceneError(scene.source, "domain.shape", shape,
                     f"must fit the device memory: {scene.node_count:.3g} nodes at {per_node} bytes"
                     + (f" and the particles' {_gib(particles)}" if particles else "")
                     + f" need about {_gib(need)}, over {have}; at most {nodes:.3g} nodes fit, e.g. {smaller}"
                     + ("" if smaller == [cube] * 3 else f" or [{cube}, {cube}, {cube}]"))


def batch_size(scene: Scene, device: str, limit: int | None = None) -> int:
    """How many scenes like this one fit on the device at once (at least 1), capped at limit."""
    from ..runtime import free_memory

    fit = max(1, math.floor(MEMORY_FRACTION * free_memory(device) / scene_bytes(scene)))
    return min(fit, limit) if limit else fit


def group(scenes: list[Scene], deriveds: list, substeps: bool = True) -> list[list[int]]:
    """Indices of the scenes grouped by structure, in order of first appearance (substeps: as structure_key)."""
    groups: dict[str, list[int]] = {}
    for i, (scene, derived) in enumerate(zip(scenes, deriveds, strict=True)):
        groups.setdefault(structure_key(scene, derived, substeps), []).append(i)
    return list(groups.values())
