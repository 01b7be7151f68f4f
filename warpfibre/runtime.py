"""Warp start-up, device choice and version information."""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata

import numpy as np


def init_warp():
    """Import and initialise Warp quietly; return the module.

    The kernel cache can be moved with WARP_CACHE_PATH (CI keeps its own). The CUDA-driver notice
    Warp prints on a machine without a GPU goes to stderr and does not touch results.
    """
    import warp as wp

    if hasattr(wp, "LOG_WARNING"):  # Warp >= 1.19: a log level replaces the quiet flag
        wp.config.log_level = wp.LOG_WARNING
    else:
        wp.config.quiet = True
    cache = os.environ.get("WARP_CACHE_PATH")
    if cache:
        wp.config.kernel_cache_dir = cache
    wp.init()
    return wp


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
