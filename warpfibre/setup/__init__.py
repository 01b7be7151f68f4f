"""From a scene file to the lattice values a run needs: scene (TOML -> frozen dataclasses), derive (targets ->
lattice values, checks), layout (sphere and fibre placement), batch (which scenes share a batch), markers and
analytic (exact references). NumPy only: no Warp, no files but the scene's."""
