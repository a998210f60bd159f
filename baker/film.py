"""Per-texel accumulators: sum, sum of squares and count, so every texel has a variance.

A split film also keeps the two parts of every sample apart -- direct (what the path found at
its first vertex: next-event estimates and what the first bounce hit) and indirect (the rest)
-- each with its own variance, so the denoiser can treat them differently.

A film also carries extra channels per sample when the samples bring them (values wider than
3 columns: the directional lightmap's SH coefficients, `baker.sh`): their sums and sums of
squares sit beside the lightmap's, over the same count."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .color import LUMA


@dataclass
class Film:
    """sum, sum_sq: (N,3) float64; count: (N,) int64 — one row per texel. direct, indirect:
    the films of the two parts of the same samples (a split film), else None."""

    sum: np.ndarray
    sum_sq: np.ndarray
    count: np.ndarray
    direct: "Film | None" = None
    indirect: "Film | None" = None
    extra: np.ndarray | None = None  # (N,C) float64 sums of the extra channels (None: none came)
    extra_sq: np.ndarray | None = None  # (N,C) their sums of squares

    @classmethod
    def zeros(cls, n: int, split: bool = False) -> "Film":
        parts = (cls.zeros(n), cls.zeros(n)) if split else (None, None)
        return cls(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, np.int64), *parts)

    def add(self, texel: np.ndarray, value: np.ndarray, direct: np.ndarray | None = None) -> None:
        """Accumulate one sample per row: texel (M,) indices, value (M,3); direct (M,3): the
        direct part of each value (a split film needs it; indirect = value - direct). A value
        (M,3+C) brings C extra channels too (`extra`, allocated on the first such sample)."""
        texel = np.ascontiguousarray(texel, np.int64)
        value = np.ascontiguousarray(value, np.float64)
        if value.shape[1] > 3:
            more = np.ascontiguousarray(value[:, 3:])
            value = np.ascontiguousarray(value[:, :3])
            if self.extra is None:
                self.extra = np.zeros((len(self.count), more.shape[1]))
                self.extra_sq = np.zeros_like(self.extra)
            _add_channels(self.extra, self.extra_sq, texel, more)
        _add(self.sum, self.sum_sq, self.count, texel, value)
        if self.direct is not None:
            if direct is None:
                raise ValueError("a split film needs the direct part of every sample")
            direct = np.ascontiguousarray(direct, np.float64)
            _add(self.direct.sum, self.direct.sum_sq, self.direct.count, texel, direct)
            _add(self.indirect.sum, self.indirect.sum_sq, self.indirect.count, texel, value - direct)

    def mean(self) -> np.ndarray:
        return self.sum / np.maximum(self.count, 1)[:, None]

    def extra_mean(self, channels: int) -> np.ndarray:
        """(N,channels) mean of the extra channels per texel (0 where none came)."""
        if self.extra is None:
            return np.zeros((len(self.count), channels))
        return self.extra / np.maximum(self.count, 1)[:, None]

    def extra_variance_of_mean(self, channels: int) -> np.ndarray:
        """(N,channels) unbiased sample variance of the extra channels' per-texel means."""
        if self.extra is None:
            return np.zeros((len(self.count), channels))
        n = np.maximum(self.count, 2)[:, None].astype(np.float64)
        return np.maximum((self.extra_sq - self.extra ** 2 / n) / (n - 1), 0.0) / n

    def variance_of_mean(self) -> np.ndarray:
        """(N,3) unbiased sample variance of the per-texel mean."""
        n = np.maximum(self.count, 2)[:, None].astype(np.float64)
        var = (self.sum_sq - self.sum ** 2 / n) / (n - 1)
        return np.maximum(var, 0.0) / n

    def relative_error(self) -> np.ndarray:
        """(N,) standard error of the luminance mean over the mean (inf where the mean is 0)."""
        m = self.mean() @ LUMA
        # var of a weighted sum ignoring channel covariance (upper bound up to correlation)
        se = np.sqrt(self.variance_of_mean() @ (LUMA ** 2))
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


@njit(nogil=True, cache=True)
def _add_channels(total, total_sq, texel, value):
    # the extra channels' sums; the count is the lightmap's (`_add`)
    for i in range(texel.shape[0]):
        t = texel[i]
        for c in range(value.shape[1]):
            v = value[i, c]
            total[t, c] += v
            total_sq[t, c] += v * v
