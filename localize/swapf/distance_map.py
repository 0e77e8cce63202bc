"""Semantic Weighted Distance Map: per map class, the distance to the nearest pixel of that class.

Computed once per map ("fit") with OpenCV's exact Euclidean distance transform, capped (default
100 px, as the published code) and stored as uint8. The planes are padded by ``pad`` pixels of the
value ``OFF_MAP`` (255) on every side, so the hot loop needs no per-sample bounds check for any
particle whose footprint stays within the padding; the likelihood's cost curve gives ``OFF_MAP``
the out-of-map cost. The padded width is rounded up to a multiple of 4 (a few more ``OFF_MAP``
columns on the right) so that rows are whole 32-bit words, which the numba kernel gathers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from localize.formats import SemanticMap

OFF_MAP = 255
#: label plane value of map pixels whose class is unknown (255 in the map): no reverse evidence
UNKNOWN_LABEL = 254


@dataclass
class DistanceMap:
    """dist : (C, H + 2 pad, W + 2 pad + slack) uint8, distance in map pixels to the nearest class-c pixel.

    Capped at ``cap``; ``OFF_MAP`` in the padding. A class absent from the map has distance ``cap``
    everywhere; ``present[c]`` says which classes occur. ``fit_seconds``: how long the fit took.
    """

    dist: np.ndarray
    cap: int
    pad: int
    meters_per_pixel: float
    classes: tuple[str, ...]
    present: np.ndarray
    fit_seconds: float = 0.0
    slack: int = 0  # OFF_MAP columns right of the padding: each row a whole number of 32-bit words
    #: (H + 2 pad, W + 2 pad + slack) uint8 class ids on the same padded grid (``OFF_MAP`` outside the
    #: map, ``UNKNOWN_LABEL`` where the map is unknown): the map class a sample lands on, for the reverse term
    labels: np.ndarray | None = None

    @classmethod
    def fit(cls, smap: SemanticMap, cap_px: int = 100, pad_px: int = 0, with_labels: bool = False) -> "DistanceMap":
        """``with_labels`` also keeps the padded label plane (the optional reverse term needs it)."""
        if not 1 <= cap_px <= 254:
            raise ValueError(f"distance cap must be in 1..254 px (stored as uint8), got {cap_px}")
        if pad_px < 0:
            raise ValueError(f"padding must be >= 0 px, got {pad_px}")
        t0 = time.perf_counter()
        labels = smap.labels
        h, w = labels.shape
        p = int(pad_px)
        wp = -(-(w + 2 * p) // 4) * 4  # whole 32-bit words per row (the slack columns are OFF_MAP)
        dist = np.full((len(smap.classes), h + 2 * p, wp), OFF_MAP, dtype=np.uint8)
        present = np.zeros(len(smap.classes), dtype=bool)
        for c in range(len(smap.classes)):
            not_c = (labels != c).astype(np.uint8)
            inner = dist[c, p : p + h, p : p + w]
            if not_c.all():
                inner[:] = cap_px
                continue
            present[c] = True
            d = cv2.distanceTransform(not_c, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            del not_c
            np.minimum(d, cap_px, out=d)
            d += 0.5
            inner[:] = d  # truncating cast in place: rounds to the nearest pixel, no temporary
            del d
        lab = None
        if with_labels:
            lab = np.full((h + 2 * p, wp), OFF_MAP, dtype=np.uint8)
            inner = lab[p : p + h, p : p + w]
            inner[:] = labels
            inner[labels >= len(smap.classes)] = UNKNOWN_LABEL
        return cls(dist, cap_px, p, smap.meters_per_pixel, tuple(smap.classes), present, time.perf_counter() - t0,
                   wp - w - 2 * p, lab)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the map itself, without the padding."""
        return self.dist.shape[1] - 2 * self.pad, self.dist.shape[2] - 2 * self.pad - self.slack

    @property
    def nbytes(self) -> int:
        return int(self.dist.nbytes) + (int(self.labels.nbytes) if self.labels is not None else 0)

    def lookup(self, cls: int, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Capped distance (px) of class ``cls`` at map points (metres); OFF_MAP outside the padding."""
        col = np.floor(np.asarray(x_m) / self.meters_per_pixel).astype(np.int64) + self.pad
        row = np.floor(np.asarray(y_m) / self.meters_per_pixel).astype(np.int64) + self.pad
        ok = (col >= 0) & (col < self.dist.shape[2]) & (row >= 0) & (row < self.dist.shape[1])
        out = np.full(col.shape, OFF_MAP, dtype=np.uint8)
        out[ok] = self.dist[cls, row[ok], col[ok]]
        return out
