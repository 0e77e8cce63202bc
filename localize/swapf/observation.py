"""From a UAV label frame to the SWA-PF observation: K pixels sampled stratified by class.

Each sample keeps its map class, its body offset in UAV pixels (u right, v forward; metres once
multiplied by the ground sampling distance of a particle's altitude) and a weight: the per-class
coefficient alpha times a centre field. Ours (``center_field: center``) counts pixels near the image
centre more: they are the least affected by perspective, relief and lens distortion. The published
code's matrix (``center_field: bowl``, its "bowl") does the opposite: 1 + the distance from the centre
in pixels of the frame resized to 400 x 400, capped at 256, so a corner pixel weighs up to 256 times
the centre.

A frame's weights sum to 1 before the per-class coefficients, so a coefficient below 1 also lowers
the frame's total weight, as the published code's alpha scales its energy. Class reliability (the UAV
segmenter's precision per map class, from its validation confusion matrix) becomes such a
coefficient (:func:`reliability_alpha`): a frame of unreliable labels then says less, and the
evidence the filter needs to confirm an estimate takes more of its frames.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from localize.camera import unit_offsets
from localize.formats import Camera
from localize.schema import ConfigError
from localize.taxonomy import IGNORE


#: the centre fields (``ObservationConfig.center_field``)
CENTER_FIELDS = ("center", "bowl")

#: the published code's bowl: frames resized to this side, distances capped at BOWL_CAP (then + 1)
BOWL_SIDE, BOWL_CAP = 400, 255.0


def center_weights(u: np.ndarray, v: np.ndarray, cam: Camera, cfg: "ObservationConfig") -> np.ndarray:
    """The centre field at offsets ``u, v`` (UAV pixels from the frame centre), before normalization."""
    if cfg.center_field == "bowl":
        d = np.hypot(u * (BOWL_SIDE / cam.width), v * (BOWL_SIDE / cam.height))
        return np.minimum(d, BOWL_CAP) + 1.0
    r2 = (u * u + v * v) / ((cam.width / 2.0) ** 2 + (cam.height / 2.0) ** 2)
    return 1.0 - (1.0 - cfg.center_edge_weight) * r2


@dataclass
class ObservationConfig:
    n_samples: int = 1024  # K, pixels sampled per frame
    stratify: bool = True  # sample every present class (an equal share, as far as it has pixels)
    stratify_power: float = 0.5  # sample weight (class pixel share / class sample share)^power: 1 keeps
    #   the per-pixel cost unbiased (the published code's, over all pixels); 0 weighs classes equally,
    #   which amplifies small spurious blobs in frames with few cues
    #: the centre field: ``center`` (ours) weighs 1 at the centre and center_edge_weight at the corners
    #: (quadratic in the radius); ``bowl`` is the published code's, 1 + the distance from the centre in
    #: pixels of a 400 x 400 frame, capped at 256 (edge pixels weigh most; center_edge_weight unused)
    center_field: str = "center"
    center_edge_weight: float = 0.5  # centre field 'center': weight at the frame corners (1 at the centre)
    central_fraction: float = 0.1  # radius (fraction of min(H, W)) of the patch that defines the
    #                                frame's central class for semantic-aligned initialization
    class_alpha: dict[str, float] = field(default_factory=dict)  # per map class coefficient, default 1
    #: per map class, the probability that a frame pixel labelled this class is that class (the UAV
    #: segmenter's precision), turned into a coefficient by :func:`reliability_alpha` (times class_alpha);
    #: classes not named are taken as reliable
    class_reliability: dict[str, float] = field(default_factory=dict)
    #: or: the UAV segmenter's confusion matrix (``confusion.csv`` of a seg checkpoint: rows the true
    #: UAV class, columns the predicted one), from which the precision per map class is computed
    #: through the mapping (:func:`precision_from_confusion`); null = none
    confusion: Optional[str] = None
    #: the class shares that precision is computed for: ``map`` (the map's own pixel shares: the flight's
    #: area, not the validation frames'), or ``validation`` (the confusion's own rows as they are)
    confusion_prior: str = "map"

    def validate(self) -> None:
        if self.n_samples < 1:
            raise ConfigError(f"observation.n_samples: got {self.n_samples}, expected >= 1")
        if not 0 <= self.stratify_power <= 1:
            raise ConfigError(f"observation.stratify_power: got {self.stratify_power}, expected [0, 1]")
        if self.center_field not in CENTER_FIELDS:
            raise ConfigError(f"observation.center_field: got {self.center_field!r}, expected one of {list(CENTER_FIELDS)}")
        if not 0 <= self.center_edge_weight <= 1:
            raise ConfigError(f"observation.center_edge_weight: got {self.center_edge_weight}, expected [0, 1]")
        if not 0 < self.central_fraction <= 0.5:
            raise ConfigError(f"observation.central_fraction: got {self.central_fraction}, expected (0, 0.5]")
        for k, v in self.class_alpha.items():
            if v < 0:
                raise ConfigError(f"observation.class_alpha.{k}: got {v}, expected >= 0")
        if self.confusion_prior not in ("map", "validation"):
            raise ConfigError(f"observation.confusion_prior: got {self.confusion_prior!r}, expected 'map' or 'validation'")
        for k, v in self.class_reliability.items():
            if not 0 <= v <= 1:
                raise ConfigError(f"observation.class_reliability.{k}: got {v}, expected a probability in [0, 1]")
        if self.class_reliability and self.confusion:
            raise ConfigError("observation.class_reliability and observation.confusion: got both, expected one "
                              "(the confusion matrix gives the reliability)")


@dataclass
class SemanticObservation:
    """K samples of one frame. cls (K,) int32 map class; u, v (K,) float32 UAV pixels; w (K,) float32 weights."""

    cls: np.ndarray
    u: np.ndarray
    v: np.ndarray
    w: np.ndarray  # sum 1 before the class coefficients (alpha x reliability)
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


def check_label_frame(uav_labels, cam: Camera) -> None:
    """A label frame must be an (H, W) uint8 array of UAV ids of the camera's size."""
    if not isinstance(uav_labels, np.ndarray) or uav_labels.dtype != np.uint8 or uav_labels.ndim != 2:
        raise ValueError(f"label frame: got {type(uav_labels).__name__} {getattr(uav_labels, 'dtype', '')} of shape "
                         f"{getattr(uav_labels, 'shape', '?')}, expected an (H, W) uint8 array of UAV class ids "
                         "(255 = unknown), e.g. a label PNG or a segmenter's ids")
    if uav_labels.shape != (cam.height, cam.width):
        raise ValueError(f"label frame is {uav_labels.shape[1]}x{uav_labels.shape[0]} px, the camera "
                         f"{cam.width}x{cam.height} (camera.yaml's width and height)")


def make_observation(
    uav_labels: np.ndarray,
    lut: np.ndarray,
    n_map_classes: int,
    cam: Camera,
    cfg: ObservationConfig,
    rng: np.random.Generator,
    map_classes: Optional[tuple[str, ...]] = None,
    reverse: Optional[np.ndarray] = None,
    alpha: Optional[np.ndarray] = None,
    floor: float = 4.0,
) -> Optional[SemanticObservation]:
    """Sample the observation from ``uav_labels`` (H, W) uint8 UAV ids, mapped by ``lut`` (256,).

    Returns None when no pixel has a known map class, or when the known ones all weigh zero
    (coefficient 0 for every class present): the step is then predict-only. ``reverse`` (C,) bool,
    the map classes a frame can show (those the mapping produces), adds the reverse term's table.
    ``alpha`` (C,): the per-class coefficients (:func:`class_coefficients`); default: those of
    ``cfg.class_alpha`` and ``cfg.class_reliability`` at ``floor`` (the sensor's ``floor``: the
    Localizer passes its own ``alpha``).
    """
    check_label_frame(uav_labels, cam)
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
    w = center_weights(u, v, cam, cfg)
    cls = flat[idx].astype(np.int32)
    if cfg.stratify and cfg.stratify_power > 0:
        share = counts / n_known
        sample_share = np.bincount(cls, minlength=n_map_classes)[:n_map_classes] / cls.size
        ratio = np.divide(share, sample_share, out=np.zeros_like(share), where=sample_share > 0)
        w = w * ratio[cls] ** cfg.stratify_power
    w = w / w.sum()
    if alpha is None and (cfg.class_alpha or cfg.class_reliability):  # reliability alone was ignored here
        alpha = class_coefficients(cfg, map_classes or tuple(str(i) for i in range(n_map_classes)), floor)
    if alpha is not None:
        w = w * alpha[cls]
        if w.sum() <= 0:
            return None
    # central class: majority known class in the central patch
    rad = max(1, int(cfg.central_fraction * min(cam.width, cam.height)))
    ch, cw = cam.height // 2, cam.width // 2
    patch = m[max(0, ch - rad) : ch + rad, max(0, cw - rad) : cw + rad].ravel()
    patch = patch[patch != IGNORE]
    central = int(np.bincount(patch, minlength=n_map_classes).argmax()) if patch.size else -1
    rev2 = None if reverse is None else _reverse_table(m, rows, cols, reverse)
    return SemanticObservation(
        cls, u.astype(np.float32), v.astype(np.float32), w.astype(np.float32), central,
        counts / n_known, n_known / flat.size, rev2,
    )


def reliability_alpha(p: float, floor: float) -> float:
    """The coefficient of a class whose frame pixels are right with probability ``p``.

    A sample's likelihood is a mixture: right, exp(-c) with c = min(d^2 / 2 sigma^2, floor) its cost;
    wrong, exp(-floor) wherever it lands (as far from its class as a miss). Its cost
    -log(p e^-c + (1 - p) e^-floor) rises from g0 = -log(p + (1 - p) e^-floor) at c = 0 to the floor;
    the coefficient is that range over the floor's, 1 - g0 / floor: 1 for p = 1, 0 for p = 0.
    """
    if not 0 <= p <= 1:
        raise ValueError(f"reliability: got {p}, expected a probability in [0, 1]")
    g0 = -math.log(p + (1.0 - p) * math.exp(-floor))
    return max(0.0, 1.0 - g0 / floor)


def class_coefficients(cfg: ObservationConfig, map_classes, floor: float = 4.0,
                       reliability: Optional[dict[str, float]] = None) -> np.ndarray:
    """Per map class (C,) the samples' coefficient: ``class_alpha`` (default 1) times
    :func:`reliability_alpha` of its reliability (``reliability`` or ``cfg.class_reliability``;
    default 1) at the sensor's ``floor``."""
    names = tuple(map_classes)
    rel = cfg.class_reliability if reliability is None else reliability
    for key, d in (("class_alpha", cfg.class_alpha), ("class_reliability", rel)):
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ConfigError(f"observation.{key}: unknown map class(es) {unknown}; map classes are {list(names)}")
    return np.array([cfg.class_alpha.get(n, 1.0) * reliability_alpha(rel.get(n, 1.0), floor) for n in names])


def read_confusion(path) -> tuple[list[str], np.ndarray]:
    """A seg checkpoint's ``confusion.csv``: (class names, (C, C) counts, rows true, columns predicted)."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise ConfigError(f"observation.confusion: cannot read {path}: {e.strerror or e}") from None
    except (UnicodeDecodeError, csv.Error) as e:
        raise ConfigError(f"observation.confusion: {path} is not a UTF-8 CSV ({e}); expected a confusion matrix CSV "
                          "(header 'truth\\pred,<class>,...')") from None
    if not rows or len(rows[0]) < 2:
        got = "empty" if not rows else f"its header {rows[0]!r} names no class columns"
        raise ConfigError(f"{path}: {got}; expected a confusion matrix CSV (header 'truth\\pred,<class>,...')")
    names = [c.strip() for c in rows[0][1:]]
    body = [r for r in rows[1:] if r]
    if [r[0].strip() for r in body] != names:
        first = [r[0] for r in body]
        shown = f"{first[:8]}" + (f" ... ({len(first)} rows)" if len(first) > 8 else "")
        raise ConfigError(f"{path}: rows {shown}, expected the header's classes {names[:8]}"
                          + (f" ... ({len(names)} classes)" if len(names) > 8 else "")
                          + " in that order (rows the true class, columns the predicted one: a seg checkpoint's "
                          "confusion.csv)")
    try:
        cm = np.array([[float(v) for v in r[1:]] for r in body])
    except ValueError:
        raise ConfigError(f"{path}: a count is not a number; expected non-negative pixel counts") from None
    if cm.shape != (len(names), len(names)) or (cm < 0).any() or not np.isfinite(cm).all():
        raise ConfigError(f"{path}: expected a {len(names)} x {len(names)} matrix of non-negative counts")
    return names, cm


def precision_from_confusion(names: list[str], cm: np.ndarray, mapping: dict, map_classes, source="confusion",
                             prior: Optional[np.ndarray] = None) -> dict[str, float]:
    """Per map class, the share of the pixels predicted as it (UAV classes mapped by ``mapping``) whose
    true UAV class maps to it too. Map classes no prediction maps to are left out (taken as reliable).

    A precision depends on how common each class is where it is measured. ``prior`` (one share per map
    class, e.g. the map's own pixel shares): the confusion's rows are first reweighted so that the true
    classes of each map class hold that share of the pixels (the UAV classes within it keep their
    validation proportions), and a true class the mapping drops (e.g. water on a map without water) holds
    none: where the map is right, the frames show its classes. Without it, the validation frames' own
    class shares are used, and a dropped true class counts as wrong."""
    unknown = sorted(set(names) - set(mapping))
    if unknown:
        raise ConfigError(f"{source}: class(es) {unknown} not in the UAV classes {sorted(mapping)}")
    target = [mapping.get(n) for n in names]
    if prior is not None:
        cm = np.asarray(cm, float).copy()
        total = cm.sum()
        for k, m in enumerate(map_classes):
            rows = [i for i, t in enumerate(target) if t == m]
            held = cm[rows].sum()
            if rows and held > 0:
                cm[rows] *= float(prior[k]) * total / held
        cm[[i for i, t in enumerate(target) if t not in map_classes]] = 0.0
    out = {}
    for m in map_classes:
        pred = [j for j, t in enumerate(target) if t == m]
        total = cm[:, pred].sum()
        if total > 0:
            out[m] = float(cm[np.ix_([i for i, t in enumerate(target) if t == m], pred)].sum() / total)
    return out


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
