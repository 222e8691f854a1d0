"""The proprio encoder's dataset statistics: Chan's parallel update over blocks.

``fit`` needs the per-dimension mean and spread of every segment's raw features. Each
block of episodes gives its own count, mean and sum of squared deviations (two passes over
the block's rows, vectorised), and the blocks are merged in order, in float64 (Chan, Golub
and LeVeque, "Algorithms for computing the sample variance", 1983):

    total = count + n;  delta = mean_b - mean
    mean += delta * (n / total);  m2 += m2_b + delta**2 * (count * n / total)

Version 0.3 merged episode by episode (a Python step per episode: about 6 s of a
million-episode fit); merging blocks gives the same statistics to float rounding
(relative differences near 1e-16, below what the float32 features can show).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SegmentMoments"]


class SegmentMoments:
    """Running count, mean and sum of squared deviations of the raw segment features."""

    def __init__(self) -> None:
        self.count = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None

    def merge_block(self, raw: np.ndarray) -> None:
        """Merge the rows of one block (``(rows, dims)`` float64); an empty block is a no-op."""
        n_b = int(raw.shape[0])
        if n_b == 0:
            return
        mean_b = raw.mean(axis=0)
        dev = raw - mean_b
        np.multiply(dev, dev, out=dev)
        m2_b = dev.sum(axis=0)
        if self.mean is None or self.m2 is None:
            self.count, self.mean, self.m2 = n_b, mean_b, m2_b
            return
        total = self.count + n_b
        delta = mean_b - self.mean
        self.mean = self.mean + delta * (n_b / total)
        self.m2 = self.m2 + m2_b + delta**2 * (self.count * n_b / total)
        self.count = total
