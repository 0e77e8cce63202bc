"""Procedural city semantic maps (WORLD_CLASSES), with building instances, heights and an RGB image.

A city is drawn in metres and rasterized at ``mpp`` m/px with OpenCV polygon fills (one call per
object, never per pixel):

1. a street grid, rotated by a random angle, with varied spacing and widths (lanes to boulevards);
2. blocks between the streets, each of a type: residential lots, commercial slabs, rotated
   "mixed" buildings, a park, or open ground;
3. a diagonal avenue and a curved (arc) road cutting across the grid;
4. water: a meandering river (major roads cross it as bridges) or a lake, with green banks;
5. tree rows along the avenues, vegetation patches, gardens;
6. buildings that touch a road or water are removed, so footprints stay clean.

Every building has an id in ``instances`` and an integer height in metres in ``heights``
(residential 5-12 m, commercial 12-40 m): the renderer needs it for the walls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np

from localize.formats import SemanticMap
from localize.taxonomy import WORLD_CLASSES

BUILDING, GROUND, ROAD, VEGETATION, WATER = (WORLD_CLASSES.index(c) for c in ("building", "ground", "road", "vegetation", "water"))


@dataclass
class City:
    """A synthetic world.

    map : SemanticMap with WORLD_CLASSES, (H, W) uint8 labels at ``map.meters_per_pixel``
    heights : (H, W) uint8, building height in whole metres (0 off buildings)
    instances : (H, W) int32, building id 1..n (0 off buildings)
    rgb : (H, W, 3) uint8 RGB image of the city seen from above (no vehicles), or None
    vehicles : (N, 5) float64 rows (x, y, heading, length, width) in metres / radians (map frame,
        heading in the yaw convention: long axis along (sin h, -cos h))
    seed : the seed it was built from (None when it was built from a Generator)
    """

    map: SemanticMap
    heights: np.ndarray
    instances: np.ndarray
    rgb: Optional[np.ndarray] = None
    vehicles: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    seed: Optional[int] = 0

    @property
    def n_buildings(self) -> int:
        return int(self.instances.max())


# --------------------------------------------------------------------------- helpers
def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def smooth_noise(shape: tuple[int, int], scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 smooth random field, zero mean, unit std, features about ``scale_px`` wide."""
    h, w = shape
    gh, gw = max(2, int(math.ceil(h / scale_px)) + 2), max(2, int(math.ceil(w / scale_px)) + 2)
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    f = cv2.resize(g, (int(gw * scale_px), int(gh * scale_px)), interpolation=cv2.INTER_CUBIC)[:h, :w]
    if f.shape != (h, w):  # tiny shapes: pad by resizing once more
        f = cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR)
    f -= f.mean()
    sd = f.std()
    return f / sd if sd > 0 else f


def blob_mask(shape: tuple[int, int], fraction: float, scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool: smooth random blobs covering about ``fraction`` of the pixels."""
    if fraction <= 0:
        return np.zeros(shape, bool)
    f = smooth_noise(shape, scale_px, rng)
    thr = np.quantile(f, 1.0 - min(fraction, 1.0))
    return f > thr


class _Canvas:
    """Rasterizes metre-space polygons into pixel arrays (mpp m/px, pixel centres at +0.5)."""

    def __init__(self, h: int, w: int, mpp: float):
        self.h, self.w, self.mpp = h, w, mpp
        self.shift = 3  # sub-pixel bits for cv2 drawing

    def px(self, pts_m: np.ndarray) -> np.ndarray:
        p = np.asarray(pts_m, float) / self.mpp - 0.5
        return np.round(p * (1 << self.shift)).astype(np.int32)

    def poly(self, img: np.ndarray, pts_m: np.ndarray, value) -> None:
        cv2.fillPoly(img, [self.px(pts_m)], value, lineType=cv2.LINE_8, shift=self.shift)

    def line(self, img: np.ndarray, pts_m: np.ndarray, width_m: float, value) -> None:
        t = max(1, int(round(width_m / self.mpp)))
        cv2.polylines(img, [self.px(pts_m)], False, value, thickness=t, lineType=cv2.LINE_8, shift=self.shift)

    def circles(self, img: np.ndarray, centres_m: np.ndarray, radii_m: np.ndarray, value) -> None:
        c = self.px(centres_m)
        r = np.maximum(1, np.round(np.asarray(radii_m) / self.mpp * (1 << self.shift))).astype(int)
        for (cx, cy), rr in zip(c, r):
            cv2.circle(img, (int(cx), int(cy)), int(rr), value, -1, lineType=cv2.LINE_8, shift=self.shift)


def _rect(cx: float, cy: float, a: float, b: float, ang: float) -> np.ndarray:
    """Corners (4, 2) of a rectangle centred at (cx, cy), half-sizes a (along ang) and b, angle ang."""
    c, s = math.cos(ang), math.sin(ang)
    ex, ey = np.array([c, s]) * a, np.array([-s, c]) * b
    ctr = np.array([cx, cy])
    return np.stack([ctr - ex - ey, ctr + ex - ey, ctr + ex + ey, ctr - ex + ey])


# --------------------------------------------------------------------------- the generator
def make_city(height: int, width: int, mpp: float = 1.0, seed: int | np.random.Generator = 0, rgb: bool = True,
              vehicle_density: float = 1.0) -> City:
    """Build a seeded procedural city.

    Parameters
    ----------
    height, width : map size in pixels (rows, columns)
    mpp : metres per pixel of the map
    seed : everything follows from ``numpy.random.default_rng(seed)`` (an int or a Generator); same seed ->
        identical city
    rgb : also paint the RGB image (textures, roof colours, sun shadows)
    vehicle_density : multiplies the default number of vehicles on the roads (0 = none)

    Returns
    -------
    City
    """
    if height < 16 or width < 16:
        raise ValueError(f"city size {height}x{width} px is too small, expected at least 16x16")
    if not mpp > 0:
        raise ValueError(f"mpp={mpp!r}, expected a positive number (m/px)")
    rng = np.random.default_rng(seed)
    H, W = int(height), int(width)
    cv = _Canvas(H, W, mpp)
    Wm, Hm = W * mpp, H * mpp
    centre = np.array([Wm / 2, Hm / 2])
    D = 0.5 * math.hypot(Wm, Hm) + 50.0

    road = np.zeros((H, W), np.uint8)
    bridge = np.zeros((H, W), np.uint8)
    veg = np.zeros((H, W), np.uint8)
    water = np.zeros((H, W), np.uint8)
    inst = np.zeros((H, W), np.int32)
    heights_of = [0]
    trees_c: list[np.ndarray] = []
    trees_r: list[np.ndarray] = []

    a0 = float(rng.uniform(-0.45, 0.45)) if rng.random() < 0.7 else 0.0
    R = _rot(a0)

    def to_map(uv: np.ndarray) -> np.ndarray:
        return np.asarray(uv, float) @ R.T + centre

    # 1. street grid in rotated coordinates (u along the first axis, v along the second)
    def grid_lines() -> tuple[np.ndarray, np.ndarray]:
        pos, wid = [], []
        p = -D + rng.uniform(0, 60)
        while p < D:
            pos.append(p)
            wid.append(float(rng.choice([7.0, 9.0, 12.0, 16.0, 24.0], p=[0.3, 0.3, 0.2, 0.12, 0.08])))
            p += rng.uniform(70.0, 170.0)
        return np.array(pos), np.array(wid)

    us, uw = grid_lines()
    vs, vw = grid_lines()
    for p, w in zip(us, uw):
        pts = to_map(np.array([[p, -D], [p, D]]))
        cv.line(road, pts, w, 1)
        if w >= 16:
            cv.line(bridge, pts, w, 1)
            _tree_row(trees_c, trees_r, to_map, rng, (p, -D), (p, D), w)
    for p, w in zip(vs, vw):
        pts = to_map(np.array([[-D, p], [D, p]]))
        cv.line(road, pts, w, 1)
        if w >= 16:
            cv.line(bridge, pts, w, 1)
            _tree_row(trees_c, trees_r, to_map, rng, (-D, p), (D, p), w)

    # 2. blocks
    for i in range(len(us) - 1):
        for j in range(len(vs) - 1):
            u0, u1 = us[i] + uw[i] / 2 + 2.0, us[i + 1] - uw[i + 1] / 2 - 2.0
            v0, v1 = vs[j] + vw[j] / 2 + 2.0, vs[j + 1] - vw[j + 1] / 2 - 2.0
            if u1 - u0 < 12 or v1 - v0 < 12:
                continue
            cm = to_map(np.array([(u0 + u1) / 2, (v0 + v1) / 2]))
            half = 0.5 * math.hypot(u1 - u0, v1 - v0)
            if cm[0] < -half or cm[1] < -half or cm[0] > Wm + half or cm[1] > Hm + half:
                continue
            _fill_block(cv, rng, to_map, a0, (u0, u1, v0, v1), inst, heights_of, veg, water, trees_c, trees_r)

    # 3. a diagonal avenue and a curved road
    ang = a0 + math.pi / 4 * rng.choice([-1, 1]) + rng.uniform(-0.2, 0.2)
    p0 = centre + rng.uniform(-0.25, 0.25, 2) * np.array([Wm, Hm])
    d = np.array([math.cos(ang), math.sin(ang)])
    wd = float(rng.uniform(14, 22))
    pts = np.stack([p0 - D * 2 * d, p0 + D * 2 * d])
    cv.line(road, pts, wd, 1)
    cv.line(bridge, pts, wd, 1)
    _tree_row(trees_c, trees_r, lambda q: np.asarray(q, float), rng, tuple(pts[0]), tuple(pts[1]), wd)
    rc = centre + rng.uniform(-0.6, 0.6, 2) * np.array([Wm, Hm])
    rr = rng.uniform(0.35, 0.7) * min(Wm, Hm)
    th = np.linspace(0, 2 * math.pi, 240)
    arc = rc + rr * np.stack([np.cos(th), np.sin(th) * rng.uniform(0.6, 1.0)], 1)
    wc = float(rng.uniform(10, 18))
    cv.line(road, arc, wc, 1)
    cv.line(bridge, arc, wc, 1)

    # 4. water: a meandering river or a lake
    if rng.random() < 0.6:
        t = np.linspace(-1.2, 1.2, 200)
        wa = a0 + math.pi / 2 * rng.choice([0, 1]) + rng.uniform(-0.4, 0.4)
        ax, nx = np.array([math.cos(wa), math.sin(wa)]), np.array([-math.sin(wa), math.cos(wa)])
        off = rng.uniform(-0.3, 0.3) * min(Wm, Hm)
        mean = (rng.uniform(60, 160) * np.sin(t * rng.uniform(3, 7) + rng.uniform(0, 6))
                + rng.uniform(20, 60) * np.sin(t * rng.uniform(9, 15)))
        pts = centre + (t[:, None] * D) * ax + (off + mean)[:, None] * nx
        cv.line(water, pts, float(rng.uniform(35, 80)), 1)
    else:
        lc = centre + rng.uniform(-0.3, 0.3, 2) * np.array([Wm, Hm])
        r0 = rng.uniform(0.1, 0.2) * min(Wm, Hm)
        th = np.linspace(0, 2 * math.pi, 120, endpoint=False)
        k = np.arange(1, 5)
        rad = r0 * (1 + (rng.uniform(0, 0.15, 4) / k * np.cos(np.outer(th, k) + rng.uniform(0, 6, 4))).sum(1))
        cv.poly(water, lc + rad[:, None] * np.stack([np.cos(th), np.sin(th) * rng.uniform(0.6, 1)], 1), 1)

    # 5. trees and vegetation patches
    tree_mask = np.zeros((H, W), np.uint8)
    if trees_c:
        cv.circles(tree_mask, np.concatenate(trees_c), np.concatenate(trees_r), 1)
    patches = blob_mask((H, W), 0.06, max(8.0, 60.0 / mpp), rng)

    # 6. compose; buildings touching roads or water are removed
    road_b = road.astype(bool)
    water_b = water.astype(bool) & ~bridge.astype(bool)
    road_b = road_b & ~(water.astype(bool) & ~bridge.astype(bool))
    k3 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    blocked = cv2.dilate((road_b | water_b).astype(np.uint8), k3).astype(bool)
    bad = np.unique(inst[blocked & (inst > 0)])
    keep = np.ones(len(heights_of), bool)
    keep[bad] = False
    keep[0] = False
    # renumber surviving buildings 1..n
    new_id = np.zeros(len(heights_of), np.int32)
    new_id[keep] = np.arange(1, int(keep.sum()) + 1)
    inst = new_id[inst]
    hts = np.zeros(int(keep.sum()) + 1, np.uint8)
    hts[1:] = np.asarray(heights_of, np.int64)[keep].clip(1, 255)

    labels = np.full((H, W), GROUND, np.uint8)
    bank = cv2.dilate(water_b.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(2 * 6 / mpp) + 1,) * 2)).astype(bool)
    labels[(veg.astype(bool) | patches | bank) & ~road_b] = VEGETATION
    labels[tree_mask.astype(bool) & (inst == 0) & ~road_b] = VEGETATION
    labels[water_b] = WATER
    labels[road_b] = ROAD
    labels[inst > 0] = BUILDING
    heights = hts[inst]

    smap = SemanticMap(labels, float(mpp), WORLD_CLASSES)
    from pipelines.synth.vehicles import place_vehicles

    vehicles = place_vehicles(smap, rng, density=vehicle_density)
    image = paint_rgb(smap, inst, heights, rng) if rgb else None
    return City(smap, heights, inst, image, vehicles, None if isinstance(seed, np.random.Generator) else int(seed))


def _tree_row(trees_c, trees_r, to_map, rng, a, b, road_w: float) -> None:
    """Trees on both sides of the segment a-b (coordinates in the frame that ``to_map`` maps)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    L = float(np.linalg.norm(b - a))
    d = (b - a) / L
    n = np.array([-d[1], d[0]])
    step = rng.uniform(8, 13)
    s = np.arange(0, L, step) + rng.uniform(0, step)
    for side in (-1, 1):
        keep = rng.random(len(s)) < 0.85
        pts = a + s[keep, None] * d + side * (road_w / 2 + 3.5) * n + rng.normal(0, 0.6, (int(keep.sum()), 2))
        trees_c.append(to_map(pts))
        trees_r.append(rng.uniform(2.0, 3.5, int(keep.sum())))


def _fill_block(cv: _Canvas, rng, to_map, a0, box, inst, heights_of, veg, water, trees_c, trees_r) -> None:
    """Fill one block (rotated-frame box u0, u1, v0, v1 in metres) with buildings / park / ground."""
    u0, u1, v0, v1 = box
    du, dv = u1 - u0, v1 - v0
    kind = rng.choice(["residential", "commercial", "mixed", "park", "open"], p=[0.45, 0.25, 0.1, 0.1, 0.1])

    def add_rect(cu, cvv, a, b, ang, h):
        heights_of.append(int(h))
        corners = _rect(cu, cvv, a, b, ang)
        cv.poly(inst, to_map(corners), len(heights_of) - 1)

    if kind == "residential":
        along_u = du >= dv
        L, S = (du, dv) if along_u else (dv, du)
        rows = 2 if S > 40 else 1
        depth = S / rows
        x = 0.0
        while x < L - 8:
            lot = min(rng.uniform(12, 26), L - x)
            for r in range(rows):
                if rng.random() < 0.08:
                    continue
                a = lot * rng.uniform(0.28, 0.42)
                b = depth * rng.uniform(0.25, 0.40)
                c_l = x + lot / 2
                c_s = r * depth + depth / 2 + (depth / 2 - b - 2) * (1 if r == 0 else -1) * rng.uniform(0, 1) * (rows == 2)
                cu, cvv = (u0 + c_l, v0 + c_s) if along_u else (u0 + c_s, v0 + c_l)
                ang = 0.0 if along_u else math.pi / 2
                add_rect(cu, cvv, a, b, ang + rng.normal(0, 0.02), rng.integers(5, 13))
                if rng.random() < 0.35:  # a garden tree
                    off = np.array([cu, cvv]) + rng.uniform(-0.5, 0.5, 2) * np.array([lot, depth])
                    trees_c.append(to_map(off[None]))
                    trees_r.append(np.array([rng.uniform(1.5, 3.0)]))
            x += lot
    elif kind == "commercial":
        nu = int(rng.integers(1, 3)) if du > 60 else 1
        nv = int(rng.integers(1, 3)) if dv > 60 else 1
        gu, gv = du / nu, dv / nv
        for i in range(nu):
            for j in range(nv):
                a = gu / 2 - rng.uniform(3, 8)
                b = gv / 2 - rng.uniform(3, 8)
                if a < 5 or b < 5:
                    continue
                if rng.random() < 0.3:  # L-shaped: two overlapping slabs of the same height
                    h = rng.integers(12, 41)
                    cu, cvv = u0 + (i + 0.5) * gu, v0 + (j + 0.5) * gv
                    add_rect(cu, cvv - b / 2, a, b / 2, 0.0, h)
                    cv.poly(inst, to_map(_rect(cu - a / 2, cvv, a / 2, b, 0.0)), len(heights_of) - 1)
                else:
                    add_rect(u0 + (i + 0.5) * gu, v0 + (j + 0.5) * gv, a, b, 0.0, rng.integers(12, 41))
    elif kind == "mixed":
        n = int(du * dv / 900) + 1
        for _ in range(n):
            a, b = rng.uniform(6, 16), rng.uniform(5, 12)
            cu, cvv = rng.uniform(u0 + a, max(u0 + a + 1, u1 - a)), rng.uniform(v0 + b, max(v0 + b + 1, v1 - b))
            add_rect(cu, cvv, a, b, rng.uniform(0, math.pi), rng.integers(6, 25))
    elif kind == "park":
        cv.poly(veg, to_map(np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])), 1)
        n = int(du * dv / 150)
        pts = np.stack([rng.uniform(u0, u1, n), rng.uniform(v0, v1, n)], 1)
        trees_c.append(to_map(pts))
        trees_r.append(rng.uniform(2, 4.5, n))
        if rng.random() < 0.3 and min(du, dv) > 50:
            cu, cvv = (u0 + u1) / 2, (v0 + v1) / 2
            cv.poly(water, to_map(_rect(cu, cvv, du * 0.2, dv * 0.15, rng.uniform(0, 3))), 1)
    else:  # open ground with a few sheds
        for _ in range(int(rng.integers(0, 3))):
            a, b = rng.uniform(5, 12), rng.uniform(4, 9)
            add_rect(rng.uniform(u0 + a, max(u0 + a + 1, u1 - a)), rng.uniform(v0 + b, max(v0 + b + 1, v1 - b)), a, b, 0.0, rng.integers(4, 9))


# --------------------------------------------------------------------------- RGB painting
ROOF_PALETTE = np.array([
    [170, 170, 168], [205, 200, 190], [150, 90, 70], [120, 118, 115], [225, 222, 215],
    [185, 160, 120], [95, 100, 110], [160, 140, 125],
], np.float32)


def paint_rgb(smap: SemanticMap, instances: np.ndarray, heights: np.ndarray, rng: np.random.Generator,
              sun_azimuth: Optional[float] = None, sun_elevation_deg: float = 50.0) -> np.ndarray:
    """Paint a top-down RGB image of a WORLD_CLASSES map: textured classes, roof colours, shadows.

    Parameters
    ----------
    smap : the world map; instances, heights : (H, W) building ids and heights (m)
    rng : numpy Generator (textures, roof colours, sun azimuth when not given)
    sun_azimuth : radians, clockwise from map up (direction towards the sun); random if None
    sun_elevation_deg : sun elevation; shadow length = height / tan(elevation)

    Returns
    -------
    (H, W, 3) uint8 RGB
    """
    labels = smap.labels
    H, W = labels.shape
    mpp = smap.meters_per_pixel
    base = np.array([
        [120, 115, 125],  # building (replaced by roof colours)
        [190, 172, 140],  # ground: dry soil
        [78, 78, 82],     # road: asphalt
        [66, 104, 50],    # vegetation
        [38, 78, 112],    # water
    ], np.float32)
    lab = np.where(labels == 255, GROUND, labels)
    img = base[np.minimum(lab, len(base) - 1)]
    n_big = smooth_noise((H, W), max(4.0, 40.0 / mpp), rng)[..., None]
    n_small = smooth_noise((H, W), max(1.5, 4.0 / mpp), rng)[..., None]
    grain = rng.standard_normal((H, W, 1)).astype(np.float32)
    amp = np.array([10, 14, 4, 18, 5], np.float32)[np.minimum(lab, 4)][..., None]
    img = img + amp * (0.7 * n_big + 0.8 * n_small) + 3.0 * grain
    # vegetation: tree-crown clumps darker / lighter
    vegm = (lab == VEGETATION)[..., None]
    img = np.where(vegm, img * (0.85 + 0.15 * np.tanh(n_small)), img)
    # roofs: one colour per building with a darker parapet rim
    if instances.max() > 0:
        n_b = int(instances.max()) + 1
        cols = ROOF_PALETTE[rng.integers(0, len(ROOF_PALETTE), n_b)] * rng.uniform(0.85, 1.1, (n_b, 1)).astype(np.float32)
        roof = cols[instances]
        b = instances > 0
        er = cv2.erode(b.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        roof = np.where((b & ~er)[..., None], roof * 0.7, roof) + 4.0 * n_small
        img = np.where(b[..., None], roof, img)
    # lane markings on wide roads: a thin light line along the road's medial axis
    road = (lab == ROAD).astype(np.uint8)
    dist = cv2.distanceTransform(road, cv2.DIST_L2, 3)
    ridge = (dist >= 5.0 / mpp) & (dist == cv2.dilate(dist, np.ones((3, 3), np.uint8)))
    img[ridge] = img[ridge] * 0.4 + 0.6 * np.array([215, 215, 200], np.float32)
    # sun shadows cast by buildings
    az = float(rng.uniform(0, 2 * math.pi)) if sun_azimuth is None else float(sun_azimuth)
    img *= _shadow_factor(heights, mpp, az, sun_elevation_deg)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _shadow_factor(heights: np.ndarray, mpp: float, azimuth: float, elevation_deg: float,
                   darkness: float = 0.55) -> np.ndarray:
    """(H, W) float32 brightness factor: ``darkness`` where a building's shadow falls, else 1.

    A point p is shadowed when the building at p + d * sun_dir (towards the sun, d in metres) is
    taller than its own height + d * tan(elevation). Computed with integer-pixel shifts.
    """
    H, W = heights.shape
    hmax = int(heights.max())
    out = np.ones((H, W), np.float32)
    if hmax == 0:
        return out
    tan_e = math.tan(math.radians(elevation_deg))
    sdir = np.array([math.sin(azimuth), -math.cos(azimuth)])  # map (x, y) direction towards the sun
    h = heights.astype(np.float32)
    shadow = np.zeros((H, W), bool)
    n = int(math.ceil(hmax / tan_e / mpp))
    for k in range(1, n + 1):
        dx, dy = int(round(k * sdir[0])), int(round(k * sdir[1]))
        d_m = math.hypot(dx, dy) * mpp
        src = np.zeros_like(h)
        ys, yd = (slice(dy, H), slice(0, H - dy)) if dy >= 0 else (slice(0, H + dy), slice(-dy, H))
        xs, xd = (slice(dx, W), slice(0, W - dx)) if dx >= 0 else (slice(0, W + dx), slice(-dx, W))
        src[yd, xd] = h[ys, xs]
        shadow |= src > h + d_m * tan_e
    out[shadow] = darkness
    return cv2.GaussianBlur(out, (3, 3), 0)
