"""From a UAV label frame to the SWA-PF observation: K pixels sampled stratified by class.

Each sample keeps its map class, its body offset in UAV pixels (u right, v forward; metres once
multiplied by the ground sampling distance of a particle's altitude) and a weight: the per-class
coefficient alpha times the centre field (pixels near the image centre count more: they are the
least affected by perspective, relief and lens distortion; the published code's centre map).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np

from localize.camera import unit_offsets
from localize.formats import Camera
from localize.schema import ConfigError
from localize.taxonomy import IGNORE


@dataclass
class ObservationConfig:
    n_samples: int = 1024  # K, pixels sampled per frame
    stratify: bool = True  # sample every present class (an equal share, as far as it has pixels)
    stratify_power: float = 0.5  # sample weight (class pixel share / class sample share)^power: 1 keeps
    #   the per-pixel cost unbiased (the published code's, over all pixels); 0 weighs classes equally,
    #   which amplifies small spurious blobs in frames with few cues
    center_edge_weight: float = 0.5  # centre field: weight at the frame corners (1 at the centre)
    central_fraction: float = 0.1  # radius (fraction of min(H, W)) of the patch that defines the
    #                                frame's central class for semantic-aligned initialization
    class_alpha: dict[str, float] = field(default_factory=dict)  # per map class coefficient, default 1

    def validate(self) -> None:
        if self.n_samples < 1:
            raise ConfigError(f"observation.n_samples: got {self.n_samples}, expected >= 1")
        if not 0 <= self.stratify_power <= 1:
            raise ConfigError(f"observation.stratify_power: got {self.stratify_power}, expected [0, 1]")
        if not 0 <= self.center_edge_weight <= 1:
            raise ConfigError(f"observation.center_edge_weight: got {self.center_edge_weight}, expected [0, 1]")
        if not 0 < self.central_fraction <= 0.5:
            raise ConfigError(f"observation.central_fraction: got {self.central_fraction}, expected (0, 0.5]")
        for k, v in self.class_alpha.items():
            if v < 0:
                raise ConfigError(f"observation.class_alpha.{k}: got {v}, expected >= 0")


@dataclass
class SemanticObservation:
    """K samples of one frame. cls (K,) int32 map class; u, v (K,) float32 UAV pixels; w (K,) float32, sum 1."""

    cls: np.ndarray
    u: np.ndarray
    v: np.ndarray
    w: np.ndarray
    central_class: int  # map class id at the frame centre (majority), -1 when unknown
    class_fraction: np.ndarray  # (C,) fraction of known pixels per map class
    known_fraction: float  # fraction of the frame's pixels with a known map class
    #: (K, C) float32 or None: squared distance (UAV pixels) from each sample to the frame's nearest
    #: pixel of map class c (unknown pixels count as any class; 0 for classes the frame cannot show,
    #: REVERSE_ABSENT_PX^2 for those it could show but does not): the reverse (map -> frame) term
    rev2: Optional[np.ndarray] = None

    @property
    def k(self) -> int:
        return int(self.cls.size)


def make_observation(
    uav_labels: np.ndarray,
    lut: np.ndarray,
    n_map_classes: int,
    cam: Camera,
    cfg: ObservationConfig,
    rng: np.random.Generator,
    map_classes: Optional[tuple[str, ...]] = None,
    reverse: Optional[np.ndarray] = None,
) -> Optional[SemanticObservation]:
    """Sample the observation from ``uav_labels`` (H, W) uint8 UAV ids, mapped by ``lut`` (256,).

    Returns None when no pixel has a known map class, or when the known ones all weigh zero
    (``class_alpha`` 0 for every class present): the step is then predict-only. ``reverse`` (C,) bool,
    the map classes a frame can show (those the mapping produces), adds the reverse term's table.
    """
    if uav_labels.shape != (cam.height, cam.width):
        raise ValueError(f"label frame is {uav_labels.shape[1]}x{uav_labels.shape[0]}, camera.yaml says {cam.width}x{cam.height}")
    m = lut[uav_labels]
    flat = m.ravel()
    known = flat != IGNORE
    n_known = int(known.sum())
    if n_known == 0:
        return None
    counts = np.bincount(flat[known], minlength=n_map_classes)[:n_map_classes]
    k = min(cfg.n_samples, n_known)
    if cfg.stratify:
        alloc = _water_fill(counts, k)
        idx = np.concatenate([_sample(np.flatnonzero(flat == c), int(alloc[c]), rng) for c in np.nonzero(alloc)[0]])
    else:
        idx = _sample(np.flatnonzero(known), k, rng)
    rows, cols = np.divmod(idx, cam.width)
    u, v = unit_offsets(cam, rows, cols)
    r2 = (u * u + v * v) / ((cam.width / 2.0) ** 2 + (cam.height / 2.0) ** 2)
    w = 1.0 - (1.0 - cfg.center_edge_weight) * r2
    cls = flat[idx].astype(np.int32)
    if cfg.stratify and cfg.stratify_power > 0:
        share = counts / n_known
        sample_share = np.bincount(cls, minlength=n_map_classes)[:n_map_classes] / cls.size
        ratio = np.divide(share, sample_share, out=np.zeros_like(share), where=sample_share > 0)
        w = w * ratio[cls] ** cfg.stratify_power
    if cfg.class_alpha:
        names = map_classes or tuple(str(i) for i in range(n_map_classes))
        unknown = sorted(set(cfg.class_alpha) - set(names))
        if unknown:
            raise ConfigError(f"observation.class_alpha: unknown map class(es) {unknown}; map classes are {list(names)}")
        alpha = np.array([cfg.class_alpha.get(n, 1.0) for n in names])
        w = w * alpha[cls]
    total = w.sum()
    if total <= 0:
        return None
    # central class: majority known class in the central patch
    rad = max(1, int(cfg.central_fraction * min(cam.width, cam.height)))
    ch, cw = cam.height // 2, cam.width // 2
    patch = m[max(0, ch - rad) : ch + rad, max(0, cw - rad) : cw + rad].ravel()
    patch = patch[patch != IGNORE]
    central = int(np.bincount(patch, minlength=n_map_classes).argmax()) if patch.size else -1
    rev2 = None if reverse is None else _reverse_table(m, rows, cols, reverse)
    return SemanticObservation(
        cls, u.astype(np.float32), v.astype(np.float32), (w / total).astype(np.float32), central,
        counts / n_known, n_known / flat.size, rev2,
    )


#: reverse term: the distance (UAV pixels) charged for a map class the frame could show but does not
REVERSE_ABSENT_PX = 1.0e4


def _reverse_table(mapped: np.ndarray, rows: np.ndarray, cols: np.ndarray, reverse: np.ndarray) -> np.ndarray:
    """(K, C) squared distances from the samples to the frame's nearest pixel of each map class.

    The frame's own distance transform per class (OpenCV, exact L2): where the map shows class c at
    a sample's ground point, the frame should show c near that pixel. Unknown pixels (255) may be any
    class, so they count as near; a class the mapping never produces carries no information (0).
    """
    C = reverse.shape[0]
    out = np.zeros((rows.size, C), np.float32)
    unknown = mapped == IGNORE
    for c in range(C):
        if not reverse[c]:
            continue
        src = (mapped == c) | unknown
        if not src.any():
            out[:, c] = REVERSE_ABSENT_PX**2
            continue
        d = cv2.distanceTransform((~src).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        out[:, c] = d[rows, cols] ** 2
    return out


def _water_fill(counts: np.ndarray, k: int) -> np.ndarray:
    """Split k samples as evenly as possible over classes, no class getting more than it has."""
    alloc = np.zeros_like(counts)
    remaining = k
    avail = counts.copy()
    while remaining > 0:
        active = np.nonzero(avail > 0)[0]
        if active.size == 0:
            break
        share = max(1, remaining // active.size)
        for c in active:
            take = min(share, int(avail[c]), remaining)
            alloc[c] += take
            avail[c] -= take
            remaining -= take
            if remaining == 0:
                break
    return alloc


def _sample(pool: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k distinct entries of pool (sorted): exact for small pools, near-distinct draws for large ones."""
    if k >= pool.size:
        return pool
    if pool.size <= 8 * k:
        return np.sort(rng.choice(pool, size=k, replace=False))
    # large pool: draw with replacement and drop the rare duplicates, topping up once
    pick = np.unique(rng.integers(0, pool.size, k))
    if pick.size < k:
        extra = rng.integers(0, pool.size, 2 * (k - pick.size))
        pick = np.unique(np.concatenate([pick, extra]))
        if pick.size > k:
            pick = np.sort(rng.choice(pick, size=k, replace=False))
    return pool[pick]
