"""Captured CUDA graphs that keep the priority of the stream each kernel was captured on.

The split step (warpfibre.near) runs the latency-bound IB chain on a second stream beside the far fluid launch. A
high-priority stream lets the block scheduler hand every multiprocessor slot that a far block frees to a waiting IB
block first, so the chain no longer queues behind the far launch's pending blocks. Stream capture copies a stream's
priority into each kernel node it records, but a graph uses those per-node priorities only when it is instantiated
with CUDA_GRAPH_INSTANTIATE_FLAG_USE_NODE_PRIORITY; Warp instantiates without it (the launch stream's priority then
applies to every node). So instantiate_with_node_priority() builds the executable graph itself, through the CUDA
driver (ctypes, libcuda), and hands it to the Warp graph, whose wp.capture_launch and clean-up then use it as their
own.
"""

from __future__ import annotations

import ctypes
import functools

#: CUgraphInstantiate_flags (cuda.h): free unfreed graph allocations on relaunch (Warp's own flag), use the per-node
#: priorities
AUTO_FREE_ON_LAUNCH = 1
USE_NODE_PRIORITY = 8

@functools.cache
def _cuda_driver():
    """libcuda with the context and instantiation entry points (loaded once; there whenever Warp runs on CUDA)."""
    cuda = ctypes.CDLL("libcuda.so.1")
    cuda.cuCtxPushCurrent_v2.argtypes = [ctypes.c_void_p]
    cuda.cuCtxPopCurrent_v2.argtypes = [ctypes.POINTER(ctypes.c_void_p)]
    cuda.cuGraphInstantiateWithFlags.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_void_p,
                                                 ctypes.c_ulonglong]
    return cuda


def instantiate_with_node_priority(graph) -> None:
    """Give a captured Warp graph (wp.ScopedCapture(...).graph, on CUDA, not yet launched) an executable graph
    instantiated with USE_NODE_PRIORITY, so that its kernels run at the priorities of the streams they were captured
    on. Raises RuntimeError with the driver's error code if the driver refuses."""
    if graph.graph_exec is not None:
        raise RuntimeError("instantiate_with_node_priority: the graph already has an executable graph (launched?)")
    cuda = _cuda_driver()
    executable = ctypes.c_void_p()
    if cuda.cuCtxPushCurrent_v2(graph.device.context) != 0:
        raise RuntimeError("instantiate_with_node_priority: cuCtxPushCurrent failed")
    try:
        code = cuda.cuGraphInstantiateWithFlags(ctypes.byref(executable), graph.graph,
                                                AUTO_FREE_ON_LAUNCH | USE_NODE_PRIORITY)
    finally:
        popped = ctypes.c_void_p()
        cuda.cuCtxPopCurrent_v2(ctypes.byref(popped))
    if code != 0:
        raise RuntimeError(f"instantiate_with_node_priority: cuGraphInstantiateWithFlags returned CUresult {code}")
    graph.graph_exec = executable  # Warp launches it, and destroys it with the graph


def executable_flags(graph) -> int:
    """The instantiation flags of a Warp graph's executable graph (cuGraphExecGetFlags; for tests and probes)."""
    get_flags = _cuda_driver().cuGraphExecGetFlags  # (CUDA 12.0 drivers and later; looked up only here)
    get_flags.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_ulonglong)]
    flags = ctypes.c_ulonglong(0)
    code = get_flags(graph.graph_exec, ctypes.byref(flags))
    if code != 0:
        raise RuntimeError(f"executable_flags: cuGraphExecGetFlags returned CUresult {code}")
    return flags.value
