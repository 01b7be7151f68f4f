"""warpfibre: flexible fibres in liquid flow, every interface resolved (after Derksen 2010).

Host side: scenes, orchestration, the fibre constraint solve, I/O and the command line. The Warp
kernels live in warpfibre.kernels (the top-level kernels/ folder of the source tree).
"""

__version__ = "0.1.0"
