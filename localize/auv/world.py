"""The AUV world: a catalog of man-made objects and their footprints (circles and segments).

An object has a class, a centre (x, y) in metres, a heading (radians, same convention as a pose's
yaw: clockwise, 0 = map up, so its long axis points along (sin h, -cos h)), a length and a width.
Its footprint follows from the class:

=========  ==========================================================================
class      footprint
=========  ==========================================================================
pipe       one segment of ``length`` along the heading
pillar     one circle of diameter ``length``
box        a closed rectangle of 4 segments, ``length`` along the heading x ``width``
tank       one circle of diameter ``length`` (a big pillar: only the class tells them apart)
wreck      an open hull of 4 segments (stern corners, midships, bow), ``length`` x ``width``
=========  ==========================================================================

Catalog file (CSV, one object per row, header required, extra columns rejected)::

    class,x,y,heading,length,width
    pipe,12.5,30.0,0.7854,8.0,0.0

``class`` is one of :data:`CLASSES`; x, y in metres (x right, y down, from the arena's top-left
corner); heading in radians; length > 0 and width >= 0 in metres (width > 0 for box and wreck).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from localize.formats import FormatError, PathLike, atomic_write_text, csv_number, csv_rows
from localize.schema import ConfigError

#: Object classes, in the order of class indices (confusion matrices use this order).
CLASSES: tuple[str, ...] = ("pipe", "pillar", "box", "tank", "wreck")
CLASS_INDEX = {c: i for i, c in enumerate(CLASSES)}
CATALOG_COLUMNS = ("class", "x", "y", "heading", "length", "width")
_NEEDS_WIDTH = ("box", "wreck")


@dataclass
class Primitives:
    """Footprint primitives of a catalog.

    circles : (C, 3) float64, cx, cy, radius (m); circle_obj : (C,) int64 owning object.
    segments : (S, 4) float64, x0, y0, x1, y1 (m); segment_obj : (S,) int64 owning object.
    """

    circles: np.ndarray
    circle_obj: np.ndarray
    segments: np.ndarray
    segment_obj: np.ndarray

    def select(self, objects: np.ndarray) -> "Primitives":
        """The primitives of a boolean mask over objects (K,)."""
        c = objects[self.circle_obj]
        s = objects[self.segment_obj]
        return Primitives(self.circles[c], self.circle_obj[c], self.segments[s], self.segment_obj[s])

    @property
    def count(self) -> int:
        return int(self.circles.shape[0] + self.segments.shape[0])


@dataclass
class Catalog:
    """K objects: cls (K,) int64 index into :data:`CLASSES`, xy (K, 2) m, heading (K,) rad,
    length (K,) m, width (K,) m."""

    cls: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    length: np.ndarray
    width: np.ndarray

    def __len__(self) -> int:
        return int(self.cls.shape[0])

    @property
    def radius(self) -> np.ndarray:
        """(K,) radius of each object's bounding circle about its centre (m)."""
        return bounding_radius(self.cls, self.length, self.width)

    def primitives(self) -> Primitives:
        circles, circle_obj, segments, segment_obj = [], [], [], []
        for k in range(len(self)):
            name = CLASSES[int(self.cls[k])]
            x, y = self.xy[k]
            c, s = _footprint(name, x, y, float(self.heading[k]), float(self.length[k]), float(self.width[k]))
            circles += c
            circle_obj += [k] * len(c)
            segments += s
            segment_obj += [k] * len(s)
        return Primitives(
            np.asarray(circles, float).reshape(-1, 3), np.asarray(circle_obj, np.int64),
            np.asarray(segments, float).reshape(-1, 4), np.asarray(segment_obj, np.int64),
        )


def bounding_radius(cls: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Radius (m) of the bounding circle of each object about its centre."""
    cls = np.asarray(cls)
    half_diag = 0.5 * np.hypot(length, width)
    return np.where((cls == CLASS_INDEX["box"]) | (cls == CLASS_INDEX["wreck"]), half_diag, 0.5 * np.asarray(length, float))


def _footprint(name: str, x: float, y: float, h: float, length: float, width: float):
    """Circles [(cx, cy, r)] and segments [(x0, y0, x1, y1)] of one object."""
    fx, fy = math.sin(h), -math.cos(h)  # forward (long axis)
    rx, ry = math.cos(h), math.sin(h)  # right

    def pt(a: float, b: float) -> tuple[float, float]:  # a along forward, b along right
        return x + a * fx + b * rx, y + a * fy + b * ry

    hl, hw = 0.5 * length, 0.5 * width
    if name in ("pillar", "tank"):
        return [(x, y, hl)], []
    if name == "pipe":
        return [], [(*pt(-hl, 0.0), *pt(hl, 0.0))]
    if name == "box":
        p = [pt(hl, -hw), pt(hl, hw), pt(-hl, hw), pt(-hl, -hw)]
        return [], [(*p[i], *p[(i + 1) % 4]) for i in range(4)]
    if name == "wreck":
        p = [pt(-hl, -hw), pt(0.0, -hw), pt(hl, 0.0), pt(0.0, hw), pt(-hl, hw)]
        return [], [(*p[i], *p[i + 1]) for i in range(4)]
    raise ValueError(f"unknown object class {name!r}; expected one of {list(CLASSES)}")


# --------------------------------------------------------------------------- catalog files
def read_catalog(path: PathLike) -> Catalog:
    """Read a catalog CSV (see the module docstring); errors name the file, line and column."""
    p = Path(path)
    cls, vals = [], []
    for lineno, row in csv_rows(p, CATALOG_COLUMNS, (), "object catalog"):
        name = row["class"].strip()
        if name not in CLASS_INDEX:
            raise FormatError(f"{p}: line {lineno}, column 'class': unknown class {name!r}, expected one of {list(CLASSES)}")
        v = [csv_number(p, lineno, c, row[c].strip()) for c in CATALOG_COLUMNS[1:]]
        _x, _y, _h, length, width = v
        if length <= 0:
            raise FormatError(f"{p}: line {lineno}, column 'length': {length}, expected > 0 metres")
        if width < 0 or (name in _NEEDS_WIDTH and width <= 0):
            raise FormatError(f"{p}: line {lineno}, column 'width': {width}, expected {'> 0' if name in _NEEDS_WIDTH else '>= 0'} metres for class {name!r}")
        cls.append(CLASS_INDEX[name])
        vals.append(v)
    if not vals:
        raise FormatError(f"{p}: no objects (no data rows)")
    a = np.asarray(vals, float)
    return Catalog(np.asarray(cls, np.int64), a[:, 0:2].copy(), a[:, 2].copy(), a[:, 3].copy(), a[:, 4].copy())


def write_catalog(path: PathLike, cat: Catalog) -> None:
    """Write a catalog CSV atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CATALOG_COLUMNS)
    for k in range(len(cat)):
        w.writerow([CLASSES[int(cat.cls[k])], repr(float(cat.xy[k, 0])), repr(float(cat.xy[k, 1])),
                    repr(float(cat.heading[k])), repr(float(cat.length[k])), repr(float(cat.width[k]))])
    atomic_write_text(path, buf.getvalue())


# --------------------------------------------------------------------------- arena generator
@dataclass
class ArenaConfig:
    """A random arena of man-made structures (sizes in metres)."""

    size_x: float = 50.0  # the arena's extent (m)
    size_y: float = 50.0
    n_objects: int = 40  # objects placed (an error when they do not fit)
    class_weights: tuple[float, float, float, float, float] = (0.25, 0.25, 0.2, 0.15, 0.15)  # order of CLASSES
    pipe_length: tuple[float, float] = (3.0, 7.0)  # [min, max] of each size, drawn uniformly (m)
    pillar_diameter: tuple[float, float] = (0.4, 1.0)
    box_length: tuple[float, float] = (1.5, 3.0)
    box_width: tuple[float, float] = (1.0, 2.0)
    tank_diameter: tuple[float, float] = (2.0, 3.5)
    wreck_length: tuple[float, float] = (4.0, 7.0)
    wreck_width: tuple[float, float] = (1.5, 2.5)
    gap: float = 1.5  # minimum free space between bounding circles of two objects
    margin: float = 1.0  # objects stay this far inside the arena
    path_clearance: float = 2.0  # free space between bounding circles and the planned path
    max_tries: int = 2000  # objects drawn before giving up
    position_tries: int = 200  # positions tried per drawn object

    def validate(self) -> None:
        if self.size_x <= 0 or self.size_y <= 0:
            raise ConfigError(f"arena.size_x/size_y: got {self.size_x} x {self.size_y}, expected > 0")
        if self.n_objects < 1:
            raise ConfigError(f"arena.n_objects: got {self.n_objects}, expected >= 1")
        if any(w < 0 for w in self.class_weights) or sum(self.class_weights) <= 0:
            raise ConfigError(f"arena.class_weights: got {self.class_weights}, expected >= 0 with a positive sum")
        for k in ("pipe_length", "pillar_diameter", "box_length", "box_width", "tank_diameter", "wreck_length", "wreck_width"):
            lo, hi = getattr(self, k)
            if not 0 < lo <= hi:
                raise ConfigError(f"arena.{k}: got [{lo}, {hi}], expected 0 < min <= max metres")
        if self.max_tries < 1 or self.position_tries < 1:
            raise ConfigError("arena.max_tries and arena.position_tries must be >= 1")
        if self.gap < 0 or self.margin < 0 or self.path_clearance < 0:
            raise ConfigError("arena.gap, arena.margin and arena.path_clearance must be >= 0")


def _point_polyline_distance(p: np.ndarray, poly: np.ndarray) -> float:
    """Distance (m) from point p (2,) to a polyline (P, 2)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    return float(np.sqrt((((a + t[:, None] * ab) - p) ** 2).sum(1)).min())


def generate_arena(cfg: ArenaConfig, rng: np.random.Generator, path: Optional[np.ndarray] = None) -> Catalog:
    """Place ``cfg.n_objects`` random non-overlapping objects; keep ``path`` (P, 2) clear if given.

    Raises ValueError when the objects do not fit after ``cfg.max_tries`` draws.
    """
    cfg.validate()
    w = np.asarray(cfg.class_weights, float)
    w = w / w.sum()
    ranges = {
        "pipe": (cfg.pipe_length, None), "pillar": (cfg.pillar_diameter, None), "box": (cfg.box_length, cfg.box_width),
        "tank": (cfg.tank_diameter, None), "wreck": (cfg.wreck_length, cfg.wreck_width),
    }
    cls, xy, heading, length, width = [], [], [], [], []
    tries = 0
    while len(cls) < cfg.n_objects:
        tries += 1
        if tries > cfg.max_tries:
            raise ValueError(f"arena: placed only {len(cls)} of {cfg.n_objects} objects after drawing {cfg.max_tries}; "
                             "lower arena.n_objects, arena.gap or arena.path_clearance")
        c = int(rng.choice(len(CLASSES), p=w))
        lr, wr = ranges[CLASSES[c]]
        L = float(rng.uniform(*lr))
        W = float(rng.uniform(*wr)) if wr is not None else 0.0
        r = float(bounding_radius(np.array([c]), np.array([L]), np.array([W]))[0])
        lo = cfg.margin + r
        if 2 * lo >= min(cfg.size_x, cfg.size_y):
            continue
        placed = None
        for _ in range(cfg.position_tries):  # retry positions for this object: keeps the class mix
            p = np.array([rng.uniform(lo, cfg.size_x - lo), rng.uniform(lo, cfg.size_y - lo)])
            if path is not None and _point_polyline_distance(p, path) < r + cfg.path_clearance:
                continue
            if xy:
                d = np.sqrt(((np.asarray(xy) - p) ** 2).sum(1))
                if np.any(d < bounding_radius(np.asarray(cls), np.asarray(length), np.asarray(width)) + r + cfg.gap):
                    continue
            placed = p
            break
        if placed is None:
            continue
        p = placed
        h = float(rng.uniform(-np.pi, np.pi))
        cls.append(c), xy.append(p), heading.append(h), length.append(L), width.append(W)
    return Catalog(np.asarray(cls, np.int64), np.asarray(xy, float), np.asarray(heading, float),
                   np.asarray(length, float), np.asarray(width, float))
