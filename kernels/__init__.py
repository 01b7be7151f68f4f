"""Device side of warpfibre: Warp kernels and wp.funcs only (installed as warpfibre.kernels)."""
