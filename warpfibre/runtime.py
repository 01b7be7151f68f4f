"""Warp start-up, device choice and version information."""

from __future__ import annotations

import os
import platform
import sys
import tempfile
from contextlib import contextmanager
from importlib import metadata

import numpy as np

#: What Warp's native library prints to stderr at start-up on a machine without an NVIDIA driver: a notice that the
#: CPU is all there is. Dropped under --quiet (init_warp(quiet=True)), held back while hold_notices() holds.
CUDA_DRIVER_NOTICE = "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver"
#: Start-up notices held back since hold_notices(); None: not holding, they are printed as they come.
_held_notices: list[str] | None = None
#: Whether init_warp has started Warp in this process (a later call only returns the module).
_started = False


def hold_notices() -> None:
    """Hold Warp's start-up notice (CUDA_DRIVER_NOTICE) back, from now until release_notices, instead of printing
    it when Warp starts: the command line says it only once a command starts its work, so that input it refuses
    before that gets its one line on stderr and nothing else."""
    global _held_notices
    _held_notices = []


def release_notices(show: bool = True) -> None:
    """Print the start-up notices held back since hold_notices (show: False under --quiet drops them), and hold no
    more."""
    global _held_notices
    held, _held_notices = _held_notices or [], None
    if show and held:
        sys.stderr.write("".join(held))
        sys.stderr.flush()


def init_warp(quiet: bool = False):
    """Import and initialise Warp quietly; return the module.

    The kernel cache can be moved with WARP_CACHE_PATH (CI keeps its own). The CUDA-driver notice Warp prints on a
    machine without a GPU goes to stderr and does not touch results; quiet (--quiet): drop it; while hold_notices
    holds, it is kept for release_notices. Every other line Warp writes to stderr at start-up still shows. Only the
    first call starts Warp, so quiet has its effect there.
    """
    global _started
    import warp as wp

    if _started:
        return wp
    if hasattr(wp, "LOG_WARNING"):  # Warp >= 1.19: a log level replaces the quiet flag
        wp.config.log_level = wp.LOG_WARNING
    else:
        wp.config.quiet = True
    cache = os.environ.get("WARP_CACHE_PATH")
    if cache:
        wp.config.kernel_cache_dir = cache
    if quiet or _held_notices is not None:
        with stderr_without((CUDA_DRIVER_NOTICE,)) as dropped:
            wp.init()
        if not quiet and _held_notices is not None:
            _held_notices.extend(dropped)
    else:
        wp.init()
    _started = True
    return wp


@contextmanager
def stderr_without(notices: tuple[str, ...]):
    """Hold back what is written to stderr (file descriptor 2, so C code's fprintf too) inside the block, then pass
    on every line except those holding one of the notices; yields the list that receives the lines dropped. A known
    notice goes, a real error still shows (after the block)."""
    dropped: list[str] = []
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to filter
        yield dropped
        return
    try:
        with tempfile.TemporaryFile() as held:
            os.dup2(held.fileno(), 2)
            try:
                yield dropped
            finally:
                sys.stderr.flush()
                os.dup2(saved, 2)
                held.seek(0)
                lines = held.read().decode(errors="replace").splitlines(keepends=True)
                dropped += [line for line in lines if any(n in line for n in notices)]
                kept = "".join(line for line in lines if not any(n in line for n in notices))
                if kept:
                    sys.stderr.write(kept)
                    sys.stderr.flush()
    finally:
        os.close(saved)


def resolve_device(requested: str | None = None) -> str:
    """The device to run on: the requested one, else cuda:0 where there is one, else cpu."""
    wp = init_warp()
    if requested in (None, "", "auto"):
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    known = [d.alias for d in wp.get_devices()]
    if requested == "cuda" and wp.is_cuda_available():
        return "cuda:0"
    if requested not in known:
        raise ValueError(f"--device {requested!r} is not available here; devices: {', '.join(known)}")
    return requested


def versions() -> dict[str, str]:
    """Versions of the interpreter and the packages a result depends on."""
    out = {"python": sys.version.split()[0], "platform": platform.platform(), "numpy": np.__version__}
    for name in ("warpfibre", "warp-lang", "h5py", "pyvista", "vtk"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def device_description(device: str) -> dict[str, str]:
    """Name and memory of a Warp device."""
    wp = init_warp()
    d = wp.get_device(device)
    info = {"alias": d.alias, "name": d.name}
    if d.is_cuda:
        info["memory_gib"] = f"{d.total_memory / 2**30:.1f}"
        info["arch"] = f"sm_{d.arch}"
    return info


def free_memory(device: str) -> int:
    """Free memory of the device in bytes (the host's available memory for the CPU: MemAvailable of /proc/meminfo,
    which counts the page cache the kernel gives back, else the free pages)."""
    wp = init_warp()
    d = wp.get_device(device)
    if d.is_cuda:
        return int(d.free_memory)
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError):
        return 8 << 30
