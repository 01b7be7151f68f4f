"""`warpfibre bench`: speed against the memory roofline measured in the same run (DESIGN.md, performance).

The roofline of a two-buffer float32 D3Q19 update is the device copy bandwidth divided by the bytes
each node moves per step: 152 (19 reads + 19 writes), plus 12 when a force field is read. The copy
bandwidth is measured here, on the same device and in the same process, by timing wp.copy of a
buffer as large as one population array (bytes read + bytes written over the time).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..core.execution import Execution
from ..core.fluid import Fluid, wp
from ..kernels.lattice import BYTES_PER_NODE, FORCE_FIELD_BYTES_PER_NODE, Q
from ..kernels.storage import BYTES_PER_POPULATION
from ..runtime import free_memory
from ..setup.batch import MEMORY_FRACTION
from ..setup.derive import FluidParameters, relaxation_rates


def copy_bandwidth(device: str, nbytes: int, repeats: int = 20) -> float:
    """Device-to-device copy bandwidth in bytes/s (read + write), best of three timings."""
    count = max(nbytes // 4, 1 << 20)
    src = wp.zeros(count, dtype=wp.float32, device=device)
    dst = wp.zeros_like(src)
    wp.copy(dst, src)
    wp.synchronize_device(device)
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeats):
            wp.copy(dst, src)
        wp.synchronize_device(device)
        best = min(best, time.perf_counter() - start)
    return 2.0 * 4 * count * repeats / best


def kernel_profile(fn, device: str, repeats: int = 10) -> list[tuple[str, float, float]]:
    """Per-kernel GPU time of fn() (CUDA activity timing over `repeats` eager calls).

    Returns [(kernel name, launches per call, ms per call)], slowest first; empty on the CPU (no activity timer).
    """
    if not wp.get_device(device).is_cuda:
        return []
    fn()
    wp.synchronize_device(device)
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    for _ in range(repeats):
        fn()
    results = wp.timing_end()
    table: dict[str, list[float]] = {}
    for r in results:
        name = r.name.split("_cuda_kernel_forward")[0]
        entry = table.setdefault(name, [0, 0.0])
        entry[0] += 1
        entry[1] += r.elapsed
    rows = [(name, count / repeats, total / repeats) for name, (count, total) in table.items()]
    return sorted(rows, key=lambda row: -row[2])


def say_profile(rows: list[tuple[str, float, float]], say, limit: int = 14) -> None:
    """Print the slowest kernels of a kernel_profile."""
    if not rows:
        return
    total = sum(r[2] for r in rows)
    say(f"  kernels (GPU time per step, {total:.4f} ms in all):")
    for name, launches, ms in rows[:limit]:
        say(f"    {name[:60]:<60} x{launches:<5g} {ms:.4f} ms")


def fluid_parameters(collision: str, tau: float = 0.8, magic: float = 3.0 / 16.0,
                     storage: str = "fp32") -> FluidParameters:
    """Periodic fluid parameters for benchmarking."""
    op, om = relaxation_rates(tau, collision, magic)
    return FluidParameters(tau=tau, viscosity=(tau - 0.5) / 3, omega_plus=op, omega_minus=om, collision=collision,
                           magic=magic, body_force=(1e-7, 0.0, 0.0), wall_axes=(),
                           wall_velocities=(((0.0,) * 3,) * 2,) * 3, shear_rate=None, expected_max_speed=0.0,
                           storage=storage)


def time_fluid_steps(fluid: Fluid, device: str, seconds: float, captured: bool) -> tuple[float, int]:
    """Seconds per step of Fluid.step, eager or replayed from a CUDA graph of one cycle: lcm(2, update_every) steps
    from a cycle boundary (a step's launches depend on its index modulo the cycle only), so a forced fluid's graph
    holds its reducing step and its update in their share."""
    cycle = math.lcm(2, fluid.update_every)

    def steps():
        for k in range(cycle):
            fluid.step(k)

    steps()  # warm: every kernel variant runs once
    wp.synchronize_device(device)
    graph = None
    if captured:
        with wp.ScopedCapture(device=device) as capture:
            steps()
        graph = capture.graph

    def one_cycle():
        if graph is not None:
            wp.capture_launch(graph)
        else:
            steps()

    start = time.perf_counter()
    one_cycle()
    wp.synchronize_device(device)
    probe = time.perf_counter() - start
    cycles = max(2, int(seconds / max(probe, 1e-6)))
    best = np.inf
    for _ in range(2):
        start = time.perf_counter()
        for _ in range(cycles):
            one_cycle()
        wp.synchronize_device(device)
        best = min(best, time.perf_counter() - start)
    return best / (cycle * cycles), cycle * cycles


def fluid_bytes_per_node(storage: str, force_field: bool) -> int:
    """Device memory per node of a bare Fluid: two population buffers as stored, density and velocity, and the force
    field where there is one."""
    return 2 * Q * BYTES_PER_POPULATION[storage] + 4 + 12 + (12 if force_field else 0)


def largest_cube(free_bytes: int, bytes_per_node: int) -> int:
    """The largest n with n^3 nodes of bytes_per_node in MEMORY_FRACTION of free_bytes (what check_memory admits)."""
    n = int((MEMORY_FRACTION * free_bytes / bytes_per_node) ** (1.0 / 3.0))
    while (n + 1) ** 3 * bytes_per_node <= MEMORY_FRACTION * free_bytes:
        n += 1
    while n > 1 and n ** 3 * bytes_per_node > MEMORY_FRACTION * free_bytes:
        n -= 1
    return n


def bench_lbm(device: str, sizes: list[int], seconds: float = 1.0, say=print, storages=("fp32",)) -> dict:
    """LBM throughput for TRT/BGK with and without a force field at each cubic size, for each population storage
    (kernels.storage): MLUPS, the share of the roofline of the bytes that storage moves (2 Q bytes per population
    per node, plus the force field's 12), memory per node and the largest cube that fits the device's free memory
    (as check_memory admits a scene); the 16-bit rows also as a ratio to the float32 row of the same case."""
    is_cuda = wp.get_device(device).is_cuda
    free = free_memory(device)
    largest = max(sizes) ** 3 * Q * 4
    bandwidth = copy_bandwidth(device, min(largest, 2 << 30), repeats=20 if is_cuda else 3)
    say(f"device {device} ({wp.get_device(device).name}): copy bandwidth {bandwidth / 1e9:.1f} GB/s "
        f"(read + write, {min(largest, 2 << 30) / 2**20:.0f} MiB buffer)")
    memory = []
    for storage in storages:
        for has_field in (False, True):
            per_node = fluid_bytes_per_node(storage, has_field)
            memory.append({"storage": storage, "force_field": has_field, "bytes_per_node": per_node,
                           "largest_cube": largest_cube(free, per_node)})
            say(f"  {storage:>6} {'with' if has_field else 'without'} force field: {per_node} bytes per node, "
                f"largest cube {memory[-1]['largest_cube']}^3 in {int(100 * MEMORY_FRACTION)} % of "
                f"{free / 2**30:.1f} GiB free")
    say(f"{'size':>6} {'storage':>7} {'collision':>9} {'force field':>11} {'mode':>8} {'ms/step':>9} {'MLUPS':>9} "
        f"{'% roofline':>10} {'x fp32':>7}")
    cases = []
    for n in sizes:
        for has_field in (False, True):
            for collision in ("trt", "bgk"):
                for storage in storages:
                    fluid = Fluid(fluid_parameters(collision, storage=storage), (n, n, n), device,
                                  force_field=has_field)
                    fluid.initialise()
                    modes = [("captured", True), ("eager", False)] if is_cuda else [("eager", False)]
                    for mode, captured in modes:
                        if mode == "eager" and is_cuda and (n != min(sizes) or storage != "fp32"):
                            continue  # eager vs captured is a launch-overhead question: report it at the small size
                        per_step, steps = time_fluid_steps(fluid, device, seconds, captured)
                        mlups = n ** 3 / per_step / 1e6
                        bytes_per_node = (2 * Q * BYTES_PER_POPULATION[storage]
                                          + (FORCE_FIELD_BYTES_PER_NODE if has_field else 0))
                        roofline = bandwidth / bytes_per_node / 1e6
                        case = {"size": n, "storage": storage, "collision": collision, "force_field": has_field,
                                "mode": mode, "ms_per_step": per_step * 1e3, "mlups": mlups,
                                "bytes_per_node": bytes_per_node, "roofline_mlups": roofline,
                                "percent_of_roofline": 100.0 * mlups / roofline, "steps_timed": steps}
                        same = [c for c in cases if c["storage"] == "fp32" and all(
                            c[k] == case[k] for k in ("size", "collision", "force_field", "mode"))]
                        case["ratio_to_fp32"] = mlups / same[0]["mlups"] if same else None
                        cases.append(case)
                        ratio = f"{case['ratio_to_fp32']:>7.3f}" if same else f"{'':>7}"
                        say(f"{n:>5}^3 {storage:>7} {collision:>9} {'yes' if has_field else 'no':>11} {mode:>8} "
                            f"{per_step * 1e3:>9.3f} {mlups:>9.1f} {case['percent_of_roofline']:>9.1f}% {ratio}")
                    del fluid
    tuning = []
    if is_cuda:
        n = max(sizes)
        say(f"threads per block at {n}^3 (TRT, no force field, captured):")
        for storage in storages:
            for block_dim in (128, 256, 512):
                fluid = Fluid(fluid_parameters("trt", storage=storage), (n, n, n), device, block_dim=block_dim)
                fluid.initialise()
                try:
                    per_step, _ = time_fluid_steps(fluid, device, seconds, True)
                except RuntimeError as error:  # a block size the kernel's registers do not allow
                    tuning.append({"size": n, "storage": storage, "block_dim": block_dim, "error": str(error)})
                    say(f"  {storage:>6} block_dim {block_dim:>4}: does not launch ({str(error)[:80]})")
                    del fluid
                    continue
                mlups = n ** 3 / per_step / 1e6
                pct = 100.0 * mlups / (bandwidth / (2 * Q * BYTES_PER_POPULATION[storage]) / 1e6)
                tuning.append({"size": n, "storage": storage, "block_dim": block_dim, "mlups": mlups,
                               "percent_of_roofline": pct})
                say(f"  {storage:>6} block_dim {block_dim:>4}: {mlups:9.1f} MLUPS {pct:6.1f}%")
                del fluid
    return {"benchmark": "lbm", "device": device, "device_name": wp.get_device(device).name,
            "copy_bandwidth_bytes_per_s": bandwidth, "free_bytes": free, "memory": memory, "cases": cases,
            "block_dim_tuning": tuning}


def free_spheres_data(size: int, count: int = 6, radius: float = 6.0) -> dict:
    """`bench spheres`' scene as scene data: `count` free spheres of `radius` placed at random in a periodic size^3
    box, moving at 0.01 along x (also the scene of docs/time_split_step.py and docs/probe_sm_sharing.py)."""
    return {"domain": {"shape": [size] * 3}, "fluid": {"tau": 0.52},
            "spheres": {"radius": radius, "arrangement": "random", "count": count, "velocity": [0.01, 0.0, 0.0]}}


def bench_spheres(device: str, size: int, count: int, radius: float, seconds: float = 1.0, say=print) -> dict:
    """Step time of a periodic box with `count` free spheres against the bare LBM step of the same box.

    The immersed-boundary stage is the difference of the two captured (CUDA) or eager (CPU) step times;
    the per-kernel breakdown comes from timing each launch group eagerly with a device sync.
    """
    from ..core.simulation import Simulation
    from ..setup.scene import scene_from_dict

    is_cuda = wp.get_device(device).is_cuda
    data = free_spheres_data(size, count, radius)
    sim = Simulation(scene_from_dict(data, "bench"), Execution(device, capture=is_cuda))
    bare = Fluid(sim.fluid.parameters, (size,) * 3, device, force_field=True)
    bare.initialise()
    bare_step, _ = time_fluid_steps(bare, device, seconds, captured=is_cuda)
    steps = max(4, int(seconds / max(bare_step, 1e-6)))
    best = best_step_time(sim, device, steps)
    other = None  # on a GPU the same scene with the other choice of split (warpfibre.near), for comparison
    if is_cuda:
        other = best_step_time(Simulation(scene_from_dict(data, "bench"), Execution(
            device, schedule=other_schedule(sim), capture=is_cuda)), device, steps)
    spheres = sim.spheres
    stages = {}

    def stage(name, fn, repeats=20):
        wp.synchronize_device(device)
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        wp.synchronize_device(device)
        stages[name] = (time.perf_counter() - start) / repeats * 1e3

    sim.fluid.settle_forces()  # the bare fluid steps must not re-apply the last step's IB force
    stage("lbm (eager)", lambda: sim.fluid.step(0))
    stage("ib coupling (eager)", lambda: [s.run(sim.step_index) for s in sim.plan.stages])
    ib = best - bare_step
    profile = kernel_profile(sim.step, device)
    say(f"{size}^3, {count} spheres of a = {radius:g} ({spheres.marker_total} markers) on {device}:")
    say(f"  bare LBM step (force field) {bare_step * 1e3:.4f} ms, full step {best * 1e3:.4f} ms "
        f"({'captured' if is_cuda else 'eager'}{overlap_label(sim)}): immersed boundary {ib * 1e3:.4f} ms = "
        f"{100 * ib / bare_step:.1f} % of the LBM step")
    if other is not None:
        say(f"  {'split' if sim.near is None else 'serial'} step instead: full step {other * 1e3:.4f} ms, immersed "
            f"boundary {(other - bare_step) * 1e3:.4f} ms = {100 * (other - bare_step) / bare_step:.1f} %")
    for name, ms in stages.items():
        say(f"  {name:<24} {ms:.4f} ms")
    say_profile(profile, say)
    return {"benchmark": "spheres", "device": device, "device_name": wp.get_device(device).name, "size": size,
            "sphere_count": count, "radius": radius, "markers": spheres.marker_total, "captured": is_cuda,
            "bare_lbm_ms": bare_step * 1e3, "step_ms": best * 1e3, "ib_ms": ib * 1e3,
            "ib_percent_of_lbm": 100 * ib / bare_step, "eager_stages_ms": stages, **overlap_numbers(sim),
            ("split_step_ms" if sim.near is None else "serial_step_ms"): None if other is None else other * 1e3,
            "kernels": [list(r) for r in profile]}


def best_step_time(sim, device: str, steps: int) -> float:
    """Seconds per step of sim.advance, the better of two runs of `steps` (even) after four warm-up steps."""
    sim.advance(4)
    wp.synchronize_device(device)
    steps += steps % 2
    best = np.inf
    for _ in range(2):
        start = time.perf_counter()
        sim.advance(steps)
        wp.synchronize_device(device)
        best = min(best, (time.perf_counter() - start) / steps)
    return best


def other_schedule(sim) -> str:
    """The schedule sim does not run ('split' for a serial one, 'serial' for a split one): the comparison row."""
    return "split" if sim.near is None else "serial"


def overlap_label(sim) -> str:
    """', IB beside the far fluid nodes (N % near)' when the step is split (warpfibre.near), else ''."""
    if sim.near is None:
        return ""
    return f", IB beside the far fluid nodes ({100 * sim.near.near_nodes_share():.1f} % near)"


def overlap_numbers(sim) -> dict:
    """The split step's numbers for a benchmark's JSON."""
    if sim.near is None:
        return {"overlap": False}
    return {"overlap": True, "near_share": sim.near.near_nodes_share(), "far_blocks": sim.near.far_blocks}


def time_contact_stage(sim, device: str, seconds: float) -> tuple[float, int]:
    """Milliseconds per lattice step of the contact work alone: the pair search (divided by the steps between
    rebuilds) plus the one-block particle kernel with contacts, less the same kernel without them at the sub-step
    count the step ran (the adaptive sub-steps may run fewer than the most), both coupled to the IB sums as the
    scene's step is; on copies of the state and of what the coupling writes (coupling_on_copies), so the scene is
    left as it was (captured as a graph on CUDA, eager elsewhere). Returns (milliseconds, the sub-steps the timed step
    ran)."""
    spheres = sim.spheres
    particles = spheres.particles
    contacts, n, quiet = particles.contacts, particles.substeps, particles.quiet_substeps
    dev = particles.device_fibres
    state = [wp.clone(a) for a in (spheres.position, spheres.velocity, spheres.angular_velocity, spheres.orientation)]
    coupling = coupling_on_copies(spheres)
    args = (coupling.load_force, coupling.load_torque, coupling.effective_mass, coupling.effective_inertia,
            coupling.effective_moment, *state)
    options = dict(dt=1.0, baumgarte=particles.baumgarte, projection=particles.projection, coupling=coupling)

    def with_contacts():
        dev.advance_step(*args, contacts=contacts, substeps=n, quiet_substeps=quiet, **options)

    search = time_stage(lambda: contacts.update(state[0]), device, seconds) / particles.rebuild_every
    full = time_stage(with_contacts, device, seconds)
    ran = int(contacts.schedule.numpy()[0])
    return search + full - time_stage(lambda: dev.advance_step(*args, substeps=ran, **options), device, seconds), ran


def coupling_on_copies(spheres):
    """The scene's kernels.rigid.SphereCoupling with everything the coupled particle paths write on copies: the loads,
    the effective masses, the velocity record, the recorded hydrodynamic loads and the internal momenta's previous
    ones. Reads the same sums, start copies and masses, so every call loads what the scene's step loaded."""
    from ..kernels import rigid

    scene_loads, scene = spheres.coupling.loads, spheres.coupling
    loads = rigid.SphereLoads()
    for name in ("sums", "use_internal", "dt", "external_force", "translational_mass", "rotational_inertia"):
        setattr(loads, name, getattr(scene_loads, name))
    for name in ("velocity_change", "angular_velocity_change", "hydro_force", "hydro_torque",
                 "internal_linear_previous", "internal_angular_previous"):
        setattr(loads, name, wp.clone(getattr(scene_loads, name)))
    coupling = rigid.SphereCoupling()
    coupling.loads = loads
    coupling.internal_linear_start, coupling.internal_angular_start = (scene.internal_linear_start,
                                                                       scene.internal_angular_start)
    for name in ("load_force", "load_torque", "effective_mass", "effective_inertia", "effective_moment"):
        setattr(coupling, name, wp.clone(getattr(scene, name)))
    return coupling


def time_stage(stage, device: str, seconds: float) -> float:
    """Milliseconds per call of a function of launches (captured as a graph on CUDA, eager elsewhere)."""
    stage()
    wp.synchronize_device(device)
    run = stage
    if wp.get_device(device).is_cuda:
        with wp.ScopedCapture(device=device) as capture:
            stage()
        graph = capture.graph

        def run():
            wp.capture_launch(graph)
    repeats, elapsed = 0, 0.0
    start = time.perf_counter()
    while elapsed < 0.2 * seconds or repeats < 5:
        run()
        repeats += 1
        wp.synchronize_device(device)
        elapsed = time.perf_counter() - start
    return elapsed / repeats * 1e3


#: The [contacts] of bench fibres' contact rows: frictionless, then with friction and with a weak cohesion (their cost
#: over the frictionless contacts: the target is at most +30 % of the contact stage).
CONTACT_VARIANTS = {"plain": {}, "friction": {"friction": 0.3},
                    "cohesion": {"cohesion": "constant", "cohesion_force": 1e-3, "cohesion_range": 0.5}}


def bench_fibres(device: str, size: int, counts: list[int], spheres: int = 6, radius: float = 6.0,
                 seconds: float = 1.0, say=print, bending_stiffness: float = 100.0) -> dict:
    """Whole-step time (IB + joints + fluid) for fibres of `spheres` spheres against the bare LBM step, with the
    joint solve on the device (captured on CUDA; on a GPU also with the other schedule, warpfibre.near) and on the
    host (NumPy, eager: one copy each way per step), and with [contacts] on the device: its whole step, and the
    contact stage alone (time_contact_stage) against the bare LBM step (target <= 5 %); then the same with friction
    and with cohesion (CONTACT_VARIANTS; each row's "contacts" says which).

    bending_stiffness: gamma of the fibres' bending joints (lattice units). The default, 100, is what every figure in
    docs/PERFORMANCE.md ran with: 3 particle sub-steps at a = 6 and tau = 0.52. The study's stiffest bending fibre
    (gamma* = 56.8 at its viscosity and u_rms) has gamma = 7.4, which takes 1 sub-step."""
    from ..core.near import AUTO_MAX_SHARE
    from ..core.simulation import Simulation
    from ..setup.scene import SceneError, scene_from_dict

    is_cuda = wp.get_device(device).is_cuda
    bare = Fluid(fluid_parameters("trt", tau=0.52), (size,) * 3, device, force_field=True)
    bare.initialise()
    bare_step, _ = time_fluid_steps(bare, device, seconds, captured=is_cuda)
    say(f"{size}^3 on {device}: bare LBM step (force field) {bare_step * 1e3:.4f} ms; fibres of {spheres} spheres, "
        f"a = {radius:g}, bending stiffness {bending_stiffness:g}")
    rows = []
    for count in counts:
        # (joint solve, contacts, schedule): the automatic schedule, then on a GPU the other one for comparison;
        # the contacts frictionless, then with friction and with cohesion on (their cost over the plain contacts)
        for joint_solve, contacts, schedule in (("device", "", "auto"), ("device", "", "other"),
                                                ("host", "", "auto"), ("device", "plain", "auto"),
                                                ("device", "friction", "auto"), ("device", "cohesion", "auto")):
            if schedule == "other":
                if not is_cuda:
                    continue
                schedule = "split" if not rows[-1]["overlap"] else "serial"
            # parallel straight fibres along x on a square grid across y-z: any count that fits, deterministic
            side = math.ceil(math.sqrt(count))
            pitch = size / side
            centres = [[size / 2 - 0.5, (i + 0.5) * pitch, (j + 0.5) * pitch] for i in range(side)
                       for j in range(side)][:count]
            data = {"domain": {"shape": [size] * 3}, "fluid": {"tau": 0.52},
                    "spheres": {"radius": radius, "velocity": [0.005, 0.0, 0.0]},
                    "fibres": {"count": count, "spheres": spheres, "joints": "bending",
                               "bending_stiffness": float(bending_stiffness),
                               "positions": centres, "directions": [[1.0, 0.0, 0.0]]}}
            if contacts:
                data["contacts"] = CONTACT_VARIANTS[contacts]
            try:
                sim = Simulation(scene_from_dict(data, "bench"), Execution(device, joint_solve, schedule))
            except SceneError as error:
                say(f"  {count} fibres: {error}")
                break
            if schedule == "split" and sim.near.capacity_share > AUTO_MAX_SHARE:
                del sim  # the bricks would cover most of the box: nothing to split
                continue
            sim.advance(4)
            wp.synchronize_device(device)
            steps = max(4, int(seconds / max(bare_step * 3, 1e-6)))
            steps += steps % 2
            start = time.perf_counter()
            sim.advance(steps)
            wp.synchronize_device(device)
            per_step = (time.perf_counter() - start) / steps
            row = {"fibres": count, "spheres_per_fibre": spheres, "joint_solve": joint_solve, "contacts": contacts,
                   "captured": sim.capture, "step_ms": per_step * 1e3, "added_ms": (per_step - bare_step) * 1e3,
                   "added_percent_of_lbm": 100 * (per_step - bare_step) / bare_step,
                   "substeps": sim.derived.substeps, **overlap_numbers(sim)}
            label = f"{joint_solve} solve{' + contacts' if contacts else ''}"
            label += f" ({contacts})" if contacts not in ("", "plain") else ""
            label += ", serial" if schedule == "serial" else (", split" if schedule == "split" else "")
            if contacts:
                ms, ran = time_contact_stage(sim, device, seconds)
                row.update({"contact_stage_ms": ms, "contact_percent_of_lbm": 100 * ms / (bare_step * 1e3),
                            "pair_list_every": sim.derived.contacts.rebuild_every, "substeps_ran": ran,
                            "quiet_substeps": sim.derived.quiet_substeps})
            rows.append(row)
            mode = f"{'captured' if sim.capture else 'eager'}{overlap_label(sim)}"
            say(f"  {count:>4} fibres, {label:>24} ({mode}): step "
                f"{per_step * 1e3:.4f} ms, +{row['added_percent_of_lbm']:.1f} % over the bare LBM step"
                + (f"; contact stage {row['contact_stage_ms']:.4f} ms = {row['contact_percent_of_lbm']:.1f} % "
                   f"(pair list every {row['pair_list_every']} steps; {row['substeps_ran']} of "
                   f"{row['substeps']} sub-steps ran)" if contacts else ""))
            if joint_solve == "device" and count == counts[-1]:
                profile = kernel_profile(sim.step, device)
                row["kernels"] = [list(r) for r in profile]
                say_profile(profile, say)
            del sim
    return {"benchmark": "fibres", "device": device, "device_name": wp.get_device(device).name, "size": size,
            "bare_lbm_ms": bare_step * 1e3, "bending_stiffness": float(bending_stiffness), "cases": rows}


def bench_turbulence(device: str, size: int, seconds: float = 1.0, every: int = 100, say=print) -> dict:
    """Cost of linear forcing in the fused kernel (with its block reductions and the per-scene update, one step in
    turbulence.update_every) and of the statistics pass, against the bare LBM step of the same periodic box
    (captured on CUDA; per-kernel times per step, averaged over a forcing cycle)."""
    from ..core.simulation import Simulation
    from ..setup.scene import scene_from_dict

    is_cuda = wp.get_device(device).is_cuda
    data = {"domain": {"shape": [size] * 3}, "initial": {"kind": "random", "wavenumber": 3},
            "turbulence": {"radius_over_eta": 8.1, "reynolds_rms": 25.0, "rms_velocity": 0.02}}
    sim = Simulation(scene_from_dict(data, "bench"), device)
    bare = Fluid(fluid_parameters("trt", tau=sim.derived.fluid.tau), (size,) * 3, device)
    bare.initialise()
    bare_step, _ = time_fluid_steps(bare, device, seconds, captured=is_cuda)
    forced_step, _ = time_fluid_steps(sim.fluid, device, seconds, captured=is_cuda)
    repeats = max(3, int(seconds / max(forced_step * 5, 1e-6)))
    sim.fluid.turbulence_sums()
    wp.synchronize_device(device)
    start = time.perf_counter()
    for _ in range(repeats):
        sim.fluid.turbulence_sums()  # two passes and a small read-back, as a statistics row costs
    statistics = (time.perf_counter() - start) / repeats
    forcing_percent = 100 * (forced_step - bare_step) / bare_step
    statistics_percent = 100 * statistics / every / forced_step
    say(f"{size}^3 on {device} ({'captured' if is_cuda else 'eager'}): bare LBM step {bare_step * 1e3:.4f} ms, with "
        f"linear forcing {forced_step * 1e3:.4f} ms (+{forcing_percent:.1f} %)")
    say(f"  statistics pass {statistics * 1e3:.4f} ms: +{statistics_percent:.2f} % of the forced step at one row "
        f"every {every} steps")
    cycle = math.lcm(2, sim.fluid.update_every)

    def forced_cycle():
        for k in range(cycle):
            sim.fluid.step(k)

    say_profile([(name, count / cycle, ms / cycle) for name, count, ms in kernel_profile(forced_cycle, device)], say)
    return {"benchmark": "turbulence", "device": device, "device_name": wp.get_device(device).name, "size": size,
            "bare_lbm_ms": bare_step * 1e3, "forced_ms": forced_step * 1e3, "forcing_percent": forcing_percent,
            "statistics_ms": statistics * 1e3, "statistics_every": every, "statistics_percent": statistics_percent}


#: Targets of bench suspension (issue: suspensions): the full step at most this many bare LBM steps, the contact
#: stage at most this share of the bare step.
SUSPENSION_STEP_TARGET, SUSPENSION_CONTACT_TARGET = 1.6, 0.15


def bench_suspension(device: str, size: int, count: int, radius: float = 6.0, seconds: float = 1.0,
                     say=print) -> dict:
    """The full step of a fibre suspension in turbulence (scenarios/suspension_turbulence.toml: six-sphere fibres in
    the paper's linearly forced turbulence, placed at random, with [contacts]; here `count` fibres of spheres of
    `radius` in size^3 from a random field) against the bare LBM step of the same box in the same run (captured on
    CUDA), the contact stage alone (time_contact_stage), the per-kernel profile, and the device memory per sphere
    (setup.batch.particle_bytes over the spheres). Targets: SUSPENSION_STEP_TARGET and SUSPENSION_CONTACT_TARGET."""
    from ..core.simulation import Simulation
    from ..setup.batch import particle_bytes
    from ..setup.scene import load_scene, scenario_path

    is_cuda = wp.get_device(device).is_cuda
    scene = load_scene(scenario_path("suspension_turbulence"),
                       [f"domain.shape=[{size},{size},{size}]", f"fibres.count={count}", f"spheres.radius={radius}",
                        "initial.kind=random", "initial.wavenumber=3"])
    sim = Simulation(scene, Execution(device, "device"))  # the joint solve in the step, as on a GPU
    bare = Fluid(fluid_parameters("trt", tau=sim.derived.fluid.tau), (size,) * 3, device, force_field=True)
    bare.initialise()
    bare_step, _ = time_fluid_steps(bare, device, seconds, captured=is_cuda)
    del bare
    steps = max(4, int(seconds / max(bare_step * 10, 1e-6)))
    per_step = best_step_time(sim, device, steps)
    contact_ms, ran = time_contact_stage(sim, device, seconds)
    spheres = sim.spheres.count
    per_sphere = particle_bytes(scene) / spheres
    ratio, contact_share = per_step / bare_step, contact_ms / (bare_step * 1e3)
    say(f"{size}^3 on {device} ({'captured' if sim.capture else 'eager'}): {count} fibres of "
        f"{scene.fibres[0].spheres} spheres (a = {scene.spheres.radius:g}, phi "
        f"{spheres * 4 / 3 * math.pi * scene.spheres.radius ** 3 / size ** 3:.3g}), turbulence, contacts")
    say(f"  bare LBM step {bare_step * 1e3:.4f} ms; full step {per_step * 1e3:.4f} ms = {ratio:.2f} bare steps "
        f"(target <= {SUSPENSION_STEP_TARGET:g}); contact stage {contact_ms:.4f} ms = {100 * contact_share:.1f} % of "
        f"the bare step (target <= {100 * SUSPENSION_CONTACT_TARGET:g} %; {ran} of {sim.derived.substeps} sub-steps "
        f"ran); {per_sphere / 2 ** 10:.1f} KiB per sphere")
    profile = kernel_profile(sim.step, device)
    say_profile(profile, say)
    return {"benchmark": "suspension", "device": device, "device_name": wp.get_device(device).name, "size": size,
            "fibres": count, "spheres": spheres, "bare_lbm_ms": bare_step * 1e3, "step_ms": per_step * 1e3,
            "step_over_bare": ratio, "step_target": SUSPENSION_STEP_TARGET, "contact_stage_ms": contact_ms,
            "contact_share_of_bare": contact_share, "contact_target": SUSPENSION_CONTACT_TARGET,
            "substeps": sim.derived.substeps, "substeps_ran": ran, "bytes_per_sphere": per_sphere,
            "kernels": [list(r) for r in profile]}


def study_scene_data(size: int, radius: float, stiffness_star: float) -> dict:
    """The study's scene (scenarios/fibre_turbulence.toml: forced turbulence, one six-sphere fibre with contacts) in
    a size^3 box with spheres of `radius`, started from a random field; stiffness_star = inf: the welded fibre."""
    import json

    from ..setup.scene import load_scene, scenario_path

    # started from a random field: the scenario's checkpoint of the spin-up need not exist here
    scene = load_scene(scenario_path("fibre_turbulence"), ["initial.kind=random"])
    data = json.loads(json.dumps(scene.to_dict()))  # nested tuples -> lists
    c = (size - 1) / 2.0
    data["domain"]["shape"] = [size] * 3
    data["initial"] = {"kind": "random", "wavenumber": 3}
    data["spheres"]["radius"] = radius
    data["turbulence"]["length"] = radius
    fibre = data["fibres"][0]
    fibre["positions"] = [[c, c, c]]
    if math.isinf(stiffness_star):
        fibre["joints"] = "stiff"
        fibre.pop("stiffness_star", None)
        fibre.pop("bending_stiffness", None)
    else:
        fibre.update({"joints": "bending", "stiffness_star": stiffness_star})
    data["output"]["render"] = False
    return data


def study_batch_scenes(size: int, radius: float, stiffness: list[float], **fibre) -> list:
    """The study's scene (study_scene_data) at each gamma* of `stiffness`, with the fibre keys `fibre` set, their
    particle sub-steps harmonised so that they run as one batch (`bench batch`' scenes)."""
    from ..setup.batch import harmonise_substeps
    from ..setup.scene import scene_from_dict

    datas = [study_scene_data(size, radius, g) for g in stiffness]
    for data in datas:
        data["fibres"][0].update(fibre)
    return harmonise_substeps([scene_from_dict(data, f"bench-{g}") for data, g in zip(datas, stiffness, strict=True)])


def bench_batch(device: str, size: int, count: int = 4, radius: float = 6.0, seconds: float = 1.0,
                say=print) -> dict:
    """Aggregate speed of `count` scenes of the study (one fibre each: the study's cases in order, gamma* = 0, 1.78,
    14.2, 56.8 and the welded fibre, then more bending stiffnesses) run as one batch, against the same scenes run one
    after the other, as MLUPS and as a share of the copy-bandwidth roofline (164 bytes per node: populations and the
    force field). On a GPU also the batch with the other schedule (warpfibre.near). Also the cost of one health-check
    pass (Simulation.all_diagnostics), per step at the scene's run.diagnostics_every."""
    from ..core.simulation import Simulation

    nodes = size ** 3
    bandwidth = copy_bandwidth(device, Q * nodes * 4)
    roofline = bandwidth / (BYTES_PER_NODE + FORCE_FIELD_BYTES_PER_NODE) / 1e6  # MLUPS
    from .study import CASES

    stiffness = ([g for _, _, g in CASES] + [100.0, 200.0, 400.0])[:count] + [1.0] * max(0, count - 8)
    scenes = study_batch_scenes(size, radius, stiffness)

    def per_step(sim) -> float:
        sim.advance(2 * sim.graph_steps)  # compile, warm up and capture before the timing
        wp.synchronize_device(device)
        probe = time.perf_counter()
        sim.advance(2)
        wp.synchronize_device(device)
        steps = max(4, int(seconds / max(time.perf_counter() - probe, 1e-6) * 2))
        steps += steps % 2
        start = time.perf_counter()
        sim.advance(steps)
        wp.synchronize_device(device)
        return (time.perf_counter() - start) / steps

    solo = []
    for scene in scenes:
        sim = Simulation(scene, device)
        solo.append(per_step(sim))
        del sim
    batch = Simulation(scenes, device)
    batched = per_step(batch)
    other = None  # on a GPU the batch with the other schedule (warpfibre.near), for comparison
    if batch.capture:
        other = per_step(Simulation(scenes, Execution(device, schedule=other_schedule(batch))))
    profile = kernel_profile(batch.step, device)
    batch.all_diagnostics()
    start = time.perf_counter()
    for _ in range(5):
        batch.all_diagnostics()
    diagnostics_ms = (time.perf_counter() - start) / 5 * 1e3
    sequential = sum(solo)
    rows = {"one_after_the_other": {"ms_per_step_of_all": sequential * 1e3, "mlups": count * nodes / sequential / 1e6},
            "batched": {"ms_per_step_of_all": batched * 1e3, "mlups": count * nodes / batched / 1e6}}
    if other is not None:
        rows["batched_split" if batch.near is None else "batched_serial"] = {
            "ms_per_step_of_all": other * 1e3, "mlups": count * nodes / other / 1e6}
    for row in rows.values():
        row["percent_of_roofline"] = 100 * row["mlups"] / roofline
    say(f"device {device} ({wp.get_device(device).name}): copy bandwidth {bandwidth / 1e9:.1f} GB/s, roofline "
        f"{roofline:.0f} MLUPS (164 B per node); {count} scenes of {size}^3 with one fibre of six spheres, a = "
        f"{radius:g}, contacts, forced turbulence ({'captured' if batch.capture else 'eager'}{overlap_label(batch)}), "
        f"{batch.derived.substeps} particle sub-steps")
    for name, row in rows.items():
        say(f"  {name.replace('_', ' '):>22}: {row['ms_per_step_of_all']:.4f} ms per step of all {count}, "
            f"{row['mlups']:.0f} MLUPS = {row['percent_of_roofline']:.1f} % of the roofline")
    say(f"  batched / one after the other: {sequential / batched:.2f} x")
    every = batch.scene.run.diagnostics_every
    say(f"  health-check pass (all scenes' totals): {diagnostics_ms:.3f} ms, {diagnostics_ms / every:.4f} ms per "
        f"step at the scene's interval of {every} steps")
    say_profile(profile, say)
    return {"benchmark": "batch", "device": device, "device_name": wp.get_device(device).name, "size": size,
            "scenes": count, "radius": radius, "copy_bandwidth_gbs": bandwidth / 1e9, "roofline_mlups": roofline,
            "solo_ms": [t * 1e3 for t in solo], **rows, "speedup": sequential / batched,
            "diagnostics_ms": diagnostics_ms, "stiffness_star": stiffness, **overlap_numbers(batch),
            "kernels": [list(r) for r in profile]}
