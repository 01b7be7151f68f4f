"""Near pairs of spheres for lubrication and contact forces (METHOD.md §5): a cell list on the device with a
fixed-capacity pair buffer, a device-side count and an overflow check the host makes every K steps.

Only the pair search is here so far; the lubrication and repulsion forces that use the pairs come next.
"""

from __future__ import annotations

import numpy as np

from .fluid import wp
from .kernels import contact as kc


class ContactList:
    """Pairs (i < j) of spheres closer than a surface gap, found on the device.

    Args:
        radius: (S,) sphere radii.
        box: (3,) periodic box lengths (lattice units).
        gap_range: surface gap below which a pair is listed (the lubrication cut-off plus a skin).
        device: Warp device; capacity: initial pair-buffer size (grown on overflow).
    """

    def __init__(self, radius: np.ndarray, box, gap_range: float, device: str, capacity: int = 1024):
        self.device, self.gap_range = device, float(gap_range)
        self.box = np.asarray(box, float)
        self.count = len(radius)
        reach = 2.0 * float(np.max(radius)) + self.gap_range
        self.cells = np.maximum(np.floor(self.box / reach).astype(int), 1)
        self.cell_size = self.box / self.cells
        n_cells = int(np.prod(self.cells))
        self.radius = wp.array(np.asarray(radius, float), dtype=wp.float64, device=device)
        self.sphere_cell = wp.zeros(self.count, dtype=wp.int32, device=device)
        self.cell_count = wp.zeros(n_cells, dtype=wp.int32, device=device)
        self.cell_start = wp.zeros(n_cells, dtype=wp.int32, device=device)
        self.cell_fill = wp.zeros(n_cells, dtype=wp.int32, device=device)
        self.cell_members = wp.zeros(self.count, dtype=wp.int32, device=device)
        self.pair_count = wp.zeros(1, dtype=wp.int32, device=device)
        self.pairs = wp.zeros(capacity, dtype=wp.vec2i, device=device)
        self.grown = 0

    def update(self, position) -> None:
        """Rebuild the cells and the pair list from (S,) vec3d positions (launches only, capturable)."""
        dev, cells, size = self.device, wp.vec3i(*self.cells.tolist()), wp.vec3d(*self.cell_size.tolist())
        self.cell_count.zero_()
        self.cell_fill.zero_()
        self.pair_count.zero_()
        wp.launch(kc.count_cells, dim=self.count, device=dev,
                  inputs=[position, size, cells, self.sphere_cell, self.cell_count])
        wp.utils.array_scan(self.cell_count, self.cell_start, inclusive=False)
        wp.launch(kc.fill_cells, dim=self.count, device=dev,
                  inputs=[self.sphere_cell, self.cell_start, self.cell_fill, self.cell_members])
        wp.launch(kc.find_pairs, dim=self.count, device=dev,
                  inputs=[position, self.radius, self.sphere_cell, self.cell_start, self.cell_count,
                          self.cell_members, cells, wp.vec3d(*self.box.tolist()), self.gap_range, self.pairs,
                          self.pair_count])

    def check_overflow(self, position) -> bool:
        """Host check (every K steps): if the buffer overflowed, grow it to fit with room and search again."""
        needed = int(self.pair_count.numpy()[0])
        if needed <= self.pairs.shape[0]:
            return False
        self.pairs = wp.zeros(int(needed * 1.5) + 16, dtype=wp.vec2i, device=self.device)
        self.grown += 1
        self.update(position)
        return True

    def pair_array(self) -> np.ndarray:
        """The listed pairs (P, 2), sorted, on the host."""
        n = min(int(self.pair_count.numpy()[0]), self.pairs.shape[0])
        pairs = self.pairs.numpy()[:n]
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if n else pairs.reshape(0, 2)
