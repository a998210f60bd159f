"""Per-texel accumulators: sum, sum of squares and count, so every texel has a variance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass
class Film:
    """sum, sum_sq: (N,3) float64; count: (N,) int64 — one row per texel."""

    sum: np.ndarray
    sum_sq: np.ndarray
    count: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> "Film":
        return cls(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, np.int64))

    def add(self, texel: np.ndarray, value: np.ndarray) -> None:
        """Accumulate one sample per row: texel (M,) indices, value (M,3)."""
        _add(self.sum, self.sum_sq, self.count, np.ascontiguousarray(texel, np.int64),
             np.ascontiguousarray(value, np.float64))

    def mean(self) -> np.ndarray:
        return self.sum / np.maximum(self.count, 1)[:, None]

    def variance_of_mean(self) -> np.ndarray:
        """(N,3) unbiased sample variance of the per-texel mean."""
        n = np.maximum(self.count, 2)[:, None].astype(np.float64)
        var = (self.sum_sq - self.sum ** 2 / n) / (n - 1)
        return np.maximum(var, 0.0) / n

    def relative_error(self) -> np.ndarray:
        """(N,) standard error of the luminance mean over the mean (inf where the mean is 0)."""
        w = np.array([0.2126, 0.7152, 0.0722])
        m = self.mean() @ w
        # var of a weighted sum ignoring channel covariance (upper bound up to correlation)
        se = np.sqrt(self.variance_of_mean() @ (w ** 2))
        return np.where(m > 0, se / np.where(m > 0, m, 1), np.inf)


@njit(nogil=True, cache=True)
def _add(total, total_sq, count, texel, value):
    # rows in order: the same sums whatever batches the samples came in
    for i in range(texel.shape[0]):
        t = texel[i]
        for c in range(3):
            v = value[i, c]
            total[t, c] += v
            total_sq[t, c] += v * v
        count[t] += 1
