"""Rotation-invariant ring descriptors: where on the map could this frame have been taken?

A generalization of SWA-PF's semantic-aligned initialization (the paper matches the frame's
central semantics): the class fractions in concentric rings around a point do not depend on yaw.
``fit`` computes them for every cell of a coarse grid over the map (box-filter convolutions of the
class masks); ``frame_descriptor`` computes the same rings from a label frame seen at a given
altitude; ``score`` is the L1 distance per grid cell, and ``sample`` draws positions from the
best-matching cells. Used for the initial particles and for recovery injection.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import cv2
import numba
import numpy as np

from localize.camera import unit_offsets
from localize.formats import Camera, SemanticMap
from localize.taxonomy import IGNORE


def _ring_kernel(r_in: float, r_out: float, cell: float) -> np.ndarray:
    half = int(np.ceil(r_out / cell))
    yy, xx = np.mgrid[-half : half + 1, -half : half + 1] * cell
    r = np.hypot(xx, yy)
    k = ((r >= r_in) & (r < r_out)).astype(np.float32)
    if k.sum() == 0:
        k[half, half] = 1.0
    return k / k.sum()


@dataclass
class RingIndex:
    """desc : (R, C, Hg, Wg) float32 class fractions per ring and grid cell (about grid_m metres: ``cell_m``)."""

    desc: np.ndarray
    ring_edges_m: tuple[float, ...]
    grid_m: float
    map_shape_m: tuple[float, float]  # (width, height)
    #: sample's last ranking (scores, (m, mf), best cells, focus cells): one frame's scores ranked once
    _ranked: Optional[tuple] = field(default=None, init=False, repr=False, compare=False)

    @property
    def cell_m(self) -> tuple[float, float]:
        """(width, height) of a grid cell in metres: ``grid_m`` up to the rounding of the map to whole cells."""
        w, h = self.map_shape_m
        return w / self.desc.shape[3], h / self.desc.shape[2]

    @classmethod
    def fit(cls, smap: SemanticMap, grid_m: float = 4.0, ring_edges_m: Sequence[float] = (0, 12, 30, 55, 85),
            classes: Optional[np.ndarray] = None) -> "RingIndex":
        """``classes`` (C,) bool: the map classes a frame can show (those the mapping produces; default all).
        A map class no frame class maps to is unknown on the frame side, so it is left out of the map's
        known pixels too: both sides' fractions are of the same classes' pixels."""
        edges = tuple(float(e) for e in ring_edges_m)
        if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])) or edges[0] < 0:
            raise ValueError(f"ring edges must be increasing and >= 0 m, got {list(edges)}")
        h, w = smap.labels.shape
        mpp = smap.meters_per_pixel
        f = mpp / grid_m
        hg, wg = max(1, int(round(h * f))), max(1, int(round(w * f)))
        C = len(smap.classes)
        masks = np.empty((C, hg, wg), np.float32)
        for c in range(C):
            # uint8 0/255 mask: a quarter of a float32 one; the area average keeps 1/255 resolution
            m = (smap.labels == c).view(np.uint8) * np.uint8(255)
            masks[c] = cv2.resize(m, (wg, hg), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        # the share of each cell's pixels with a map class a frame can show (not 255, not a class the
        # mapping drops: on a shore with water mapped to null, ground was 0.81 of a ring on the map, 1.0 on
        # the frame, and the true cell ranked 1002nd of 2500)
        known = masks.sum(0) if classes is None else masks[np.asarray(classes, bool)].sum(0)
        R = len(edges) - 1
        desc = np.empty((R, C, hg, wg), np.float32)
        for r in range(R):
            k = _ring_kernel(edges[r], edges[r + 1], grid_m)
            # fractions of the ring's known pixels (off the map and unknown pixels left out), as the frame's
            # are of its known pixels: a frame with unknown pixels (a class the map lacks, e.g. water) or
            # at the map's edge still matches its true cell
            kr = cv2.filter2D(known, -1, k, borderType=cv2.BORDER_CONSTANT)
            inv = (1.0 / np.maximum(kr, 0.5)).astype(np.float32)
            for c in range(C):
                desc[r, c] = cv2.filter2D(masks[c], -1, k, borderType=cv2.BORDER_CONSTANT) * inv
        return cls(desc, edges, grid_m, (w * mpp, h * mpp))

    def frame_descriptor(self, mapped: np.ndarray, cam: Camera, alt: float, stride: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Ring class fractions (R, C) of a frame in map class ids, and which rings the frame covers.

        Computed on every ``stride``-th pixel in each direction: fractions over thousands of pixels
        barely change, and the cost falls by stride^2.
        """
        key = (cam, stride)
        if getattr(self, "_radius_key", None) != key:
            rows = np.arange(stride // 2, cam.height, stride)
            cols = np.arange(stride // 2, cam.width, stride)
            cc, rr = np.meshgrid(cols, rows)
            u, v = unit_offsets(cam, rr, cc)
            self._radius_px = np.hypot(u, v).ravel()
            self._radius_key = key
        mapped = mapped[stride // 2 :: stride, stride // 2 :: stride]
        s = float(cam.meters_per_pixel(alt))
        r = self._radius_px * s
        edges = np.asarray(self.ring_edges_m)
        R, C = self.desc.shape[:2]
        inscribed = s * min(cam.width, cam.height) / 2.0
        usable = edges[1:] <= inscribed + 1e-9
        ring = np.searchsorted(edges, r, side="right") - 1
        lab = mapped.ravel()
        ok = (ring >= 0) & (ring < R) & (lab != IGNORE)
        hist = np.bincount(ring[ok] * C + lab[ok], minlength=R * C).reshape(R, C).astype(np.float32)
        tot = np.bincount(ring[(ring >= 0) & (ring < R)], minlength=R).astype(np.float32)
        n_known = hist.sum(1)
        frac = hist / np.maximum(n_known, 1.0)[:, None]  # of the known pixels, as the map's (fit)
        known = n_known / np.maximum(tot, 1.0)
        usable &= known > 0.5  # a ring mostly unknown says little
        return frac, usable

    def score(self, frac: np.ndarray, usable: np.ndarray, class_mask: Optional[np.ndarray] = None) -> np.ndarray:
        """Mean L1 distance per grid cell (Hg, Wg) over the usable rings; inf when none is usable."""
        return self.best_score(frac[None], usable[None], class_mask)[0]

    def best_score(self, fracs: np.ndarray, usable: np.ndarray, class_mask: Optional[np.ndarray] = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """For L frame descriptors at once (e.g. one per altitude layer): per grid cell the best
        (lowest) score over them (Hg, Wg) float32 and which one gave it (Hg, Wg) int16 (the first on ties).

        One fused pass over the grid (numba): the per-ring, per-class numpy version made a temporary
        per term: the fused pass made probes about 3x cheaper (swapf_speed.md).
        """
        fracs = np.ascontiguousarray(fracs, np.float32)
        usable = np.ascontiguousarray(usable, np.bool_)
        cm = np.ones(self.desc.shape[1], np.bool_) if class_mask is None else np.ascontiguousarray(class_mask, np.bool_)
        best = np.empty(self.desc.shape[2:], np.float32)
        layer = np.empty(self.desc.shape[2:], np.int16)
        _best_l1(self.desc, fracs, usable, cm, best, layer)
        return best, layer

    def sample(self, n: int, score: np.ndarray, rng: np.random.Generator, top_fraction: float,
               focus: float = 0.0, focus_fraction: float = 0.1) -> np.ndarray:
        """n positions (n, 2) in metres, uniform within the best ``top_fraction`` of the cells; a share
        ``focus`` of them within the best ``focus_fraction`` of those (the true place often ranks
        among the very best cells: denser candidates there find its yaw sooner)."""
        flat = score.ravel()
        m = max(1, int(round(top_fraction * flat.size)))
        mf = max(1, int(round(focus_fraction * m)))
        c = self._ranked
        if c is not None and c[0] is score and c[1] == (m, mf):  # the same scores ranked again: reuse
            best, top = c[2], c[3]
        else:
            finite = np.isfinite(flat)
            if not finite.any():
                raise ValueError("no usable ring: cannot score the map")
            key = flat if finite.all() else np.where(finite, flat, np.inf)
            best = np.argpartition(key, m - 1)[:m]
            top = best[np.argpartition(key[best], mf - 1)[:mf]] if mf < m else best
            self._ranked = (score, (m, mf), best, top)
        pick = best[rng.integers(0, best.size, n)]
        k = int(round(focus * n))
        if k and mf < m:
            pick[:k] = top[rng.integers(0, mf, k)]
        r, c = np.divmod(pick, score.shape[1])
        cw, ch = self.cell_m
        x = (c + rng.random(n)) * cw
        y = (r + rng.random(n)) * ch
        w, h = self.map_shape_m
        return np.column_stack([np.clip(x, 0, w - 1e-6), np.clip(y, 0, h - 1e-6)])


@numba.njit(parallel=True, cache=True, nogil=True)
def _best_l1(desc, fracs, usable, cm, best, layer):  # pragma: no cover - jitted
    """best[y, x] = min over l of mean over usable rings r of sum over classes c in cm of
    |desc[r, c, y, x] - fracs[l, r, c]| (inf where layer l has no usable ring); layer = its argmin.
    Rows in parallel; each term a contiguous (vectorized) pass over the row."""
    R, C, H, W = desc.shape
    L = fracs.shape[0]
    for y in numba.prange(H):
        acc = np.empty(W, np.float32)
        for x in range(W):
            best[y, x] = np.inf
            layer[y, x] = 0
        for li in range(L):
            nu = 0
            acc[:] = 0.0
            for r in range(R):
                if usable[li, r]:
                    nu += 1
                    for c in range(C):
                        if cm[c]:
                            f = fracs[li, r, c]
                            row = desc[r, c, y]
                            for x in range(W):
                                acc[x] += abs(row[x] - f)
            if nu == 0:
                continue
            inv = np.float32(1.0) / np.float32(nu)
            for x in range(W):
                sc = acc[x] * inv
                if sc < best[y, x]:
                    best[y, x] = sc
                    layer[y, x] = li
