"""Segmentation-noise model for UAV label frames, and a map-change model for semantic maps.

Segmentation errors of real networks are blobby and sit on boundaries, so each component works on
smooth random blobs or on class boundaries rather than on independent pixels:

- ``confusion``: fraction of pixels, in blobs, relabelled to a confusable class (``CONFUSABLE``, per
  frame one of each class's alternatives: roof -> wall / ground / road, wall -> roof / ground,
  ground -> road / vegetation / roof, road -> ground / vehicle, vegetation -> ground,
  water -> ground / vegetation / road, vehicle -> road / roof);
- ``boundary_px``: boundaries moved by this order of pixels: one random class per frame is dilated or
  eroded by ``round(boundary_px)`` pixels (cv2 morphology; an eroded rim takes the highest class id
  among its neighbours), then every boundary is jittered by a smooth displacement field whose x and y
  components have a standard deviation of ``boundary_px / 2`` pixels (so a few pixels of a frame move
  by up to about 2.2 x ``boundary_px``);
- ``drop``: fraction of pixels, in blobs, set to 255 (the network is unsure);
- ``spurious``: fraction of pixels, in blobs, set to one random class per frame (over unknown pixels
  too).

``blob_px`` is the typical blob size. Presets: none, light, medium, strong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from localize.formats import SemanticMap
from localize.taxonomy import IGNORE, UAV_CLASSES
from pipelines.synth.city import blob_mask, smooth_noise

#: UAV class -> classes a segmenter confuses it with
CONFUSABLE: dict[str, tuple[str, ...]] = {
    "roof": ("wall", "ground", "road"),
    "wall": ("roof", "ground"),
    "ground": ("road", "vegetation", "roof"),
    "road": ("ground", "vehicle"),
    "vegetation": ("ground",),
    "water": ("ground", "vegetation", "road"),
    "vehicle": ("road", "roof"),
}


@dataclass(frozen=True)
class SegNoise:
    """Named segmentation-noise strengths (fractions of pixels, pixels). All zero = no noise."""

    confusion: float = 0.0
    boundary_px: float = 0.0
    drop: float = 0.0
    spurious: float = 0.0
    blob_px: float = 24.0

    @classmethod
    def preset(cls, name: str) -> "SegNoise":
        """``none``, ``light``, ``medium``, ``strong``."""
        if name not in SEG_NOISE_PRESETS:
            raise ValueError(f"unknown segmentation noise preset {name!r}; expected one of {list(SEG_NOISE_PRESETS)}")
        return SEG_NOISE_PRESETS[name]

    @property
    def is_zero(self) -> bool:
        return not (self.confusion or self.boundary_px or self.drop or self.spurious)

    def apply(self, labels: np.ndarray, rng: np.random.Generator, classes=UAV_CLASSES) -> np.ndarray:
        """Noisy copy of a (H, W) uint8 label frame (class ids of ``classes``, 255 kept as is)."""
        out = labels.copy()
        if self.is_zero:
            return out
        H, W = out.shape
        n = len(classes)
        if self.boundary_px > 0:
            r = int(round(self.boundary_px))
            present = [c for c in np.unique(out) if c != IGNORE]
            if r >= 1 and present:
                c = int(rng.choice(present))
                k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
                m = (out == c).astype(np.uint8)
                if rng.random() < 0.5:  # dilate class c over its neighbours
                    grown = cv2.dilate(m, k).astype(bool) & (out != IGNORE)
                    out[grown] = c
                else:  # erode class c: its rim takes the neighbouring labels
                    rim = m.astype(bool) & ~cv2.erode(m, k).astype(bool)
                    filled = cv2.dilate(np.where(m.astype(bool), 0, out + 1).astype(np.uint8), k)  # neighbour id + 1
                    take = rim & (filled > 0)
                    out[take] = filled[take] - 1
            # smooth jitter of all boundaries
            dx = smooth_noise((H, W), max(8.0, self.blob_px), rng) * (self.boundary_px / 2.0)
            dy = smooth_noise((H, W), max(8.0, self.blob_px), rng) * (self.boundary_px / 2.0)
            jj, ii = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
            out = cv2.remap(out, jj + dx, ii + dy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        if self.confusion > 0:
            m = blob_mask((H, W), self.confusion, self.blob_px, rng) & (out != IGNORE)
            lut = np.arange(256, dtype=np.uint8)
            for i, name in enumerate(classes):
                alts = [classes.index(a) for a in CONFUSABLE.get(name, ()) if a in classes]
                if alts:
                    lut[i] = alts[int(rng.integers(len(alts)))]
            out[m] = lut[out[m]]
        if self.spurious > 0:
            m = blob_mask((H, W), self.spurious, self.blob_px, rng)
            out[m] = int(rng.integers(n))
        if self.drop > 0:
            out[blob_mask((H, W), self.drop, self.blob_px, rng)] = IGNORE
        return out


SEG_NOISE_PRESETS: dict[str, SegNoise] = {
    "none": SegNoise(),
    "light": SegNoise(confusion=0.02, boundary_px=1.0, drop=0.01, spurious=0.01),
    "medium": SegNoise(confusion=0.05, boundary_px=2.0, drop=0.03, spurious=0.02),
    "strong": SegNoise(confusion=0.12, boundary_px=4.0, drop=0.08, spurious=0.05),
}


def as_seg_noise(noise) -> Optional[SegNoise]:
    """None, a preset name or a SegNoise -> SegNoise or None."""
    if noise is None or isinstance(noise, SegNoise):
        return noise
    if isinstance(noise, str):
        return SegNoise.preset(noise)
    if isinstance(noise, dict):
        return SegNoise(**noise)
    raise TypeError(f"noise={noise!r}, expected None, a preset name {list(SEG_NOISE_PRESETS)} or a SegNoise")


# --------------------------------------------------------------------------- map changes
def change_map(smap: SemanticMap, rng: np.random.Generator, fraction: float = 0.2, add_share: float = 0.5,
               class_name: str = "building", onto: str = "ground") -> tuple[SemanticMap, dict]:
    """Simulate an outdated map: remove and add buildings.

    ``n = round(fraction * B)`` buildings change (B = 4-connected building blobs in the map):
    ``round(n * (1 - add_share))`` existing blobs become ``onto`` (ground), and ``n - removed`` new
    rectangular buildings (8-30 m sides, 4-15 m when space is scarce) are placed on ``onto`` pixels at least 3 m from any other
    building, road or water, so each stays a separate blob.

    Returns
    -------
    (changed SemanticMap, info) with info = {"buildings": B, "removed": r, "added": a}; ``added`` can
    fall short of ``n - removed`` on a crowded map (no free space left), so read it from ``info``.
    """
    if not 0 <= fraction <= 1 or not 0 <= add_share <= 1:
        raise ValueError(f"fraction={fraction}, add_share={add_share}: expected values in [0, 1]")
    b_id, g_id = smap.classes.index(class_name), smap.classes.index(onto)
    labels = smap.labels.copy()
    b = (labels == b_id).astype(np.uint8)
    nb, cc = cv2.connectedComponents(b, connectivity=4)
    B = nb - 1
    n = int(round(fraction * B))
    n_rm = int(round(n * (1 - add_share)))
    n_add = n - n_rm
    if n_rm:
        gone = rng.choice(np.arange(1, nb), size=n_rm, replace=False)
        lut = np.zeros(nb, bool)
        lut[gone] = True
        labels[lut[cc]] = g_id
    mpp = smap.meters_per_pixel
    free = (labels == g_id).astype(np.uint8)
    clear = int(np.ceil(3.0 / mpp))
    ok = cv2.erode(free, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * clear + 1, 2 * clear + 1)))
    added, tries = 0, 0
    H, W = labels.shape
    cand_r, cand_c = np.nonzero(ok)  # centres where a building with its clearance can start
    while added < n_add and tries < 50 * max(n_add, 1) and len(cand_r):
        tries += 1
        a, bb = rng.uniform(4, 15, 2) / mpp * (0.5 if tries > 25 * n_add else 1.0)
        ang = rng.uniform(0, np.pi)
        pick = int(rng.integers(len(cand_r)))
        cx, cy = cand_c[pick] + 0.5, cand_r[pick] + 0.5
        c, s = np.cos(ang), np.sin(ang)
        pts = np.array([[cx - a * c + bb * s, cy - a * s - bb * c], [cx + a * c + bb * s, cy + a * s - bb * c],
                        [cx + a * c - bb * s, cy + a * s + bb * c], [cx - a * c - bb * s, cy - a * s + bb * c]])
        x0, y0 = np.floor(pts.min(0)).astype(int) - clear - 1
        x1, y1 = np.ceil(pts.max(0)).astype(int) + clear + 2
        if x0 < 0 or y0 < 0 or x1 > W or y1 > H:
            continue
        roi = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillPoly(roi, [np.round(pts - [x0, y0]).astype(np.int32)], 1)
        if not roi.any():
            continue
        grown = cv2.dilate(roi, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * clear + 1, 2 * clear + 1)))
        if np.any(grown.astype(bool) & (free[y0:y1, x0:x1] == 0)) or not np.all(ok[y0:y1, x0:x1][roi.astype(bool)]):
            continue
        labels[y0:y1, x0:x1][roi.astype(bool)] = b_id
        free[y0:y1, x0:x1][grown.astype(bool)] = 0  # keep later additions apart
        ok[y0:y1, x0:x1][grown.astype(bool)] = 0
        added += 1
    out = SemanticMap(labels, smap.meters_per_pixel, smap.classes, smap.crs, smap.geotransform)
    return out, {"buildings": B, "removed": n_rm, "added": added}
