"""Render UAV label frames and RGB frames from a world map, with perspective walls and vehicles.

Geometry is that of :mod:`localize.camera` (the README's conventions): pixel (i, j) of a nadir
pinhole at pose (x, y, alt, yaw) sees the ground point pose + u right + v forward,
u = (j + 0.5 - W/2) s, v = (H/2 - i - 0.5) s, s = 2 alt tan(hfov/2) / W. The whole frame is one
affine map of the world map, so the ground pass is a single ``cv2.warpAffine``.

Buildings (when a height map is given): the ray through a pixel whose ground point is G crosses
height z at the horizontal point Q(z) = C + (G - C)(alt - z)/alt (C = the nadir point), which is the
same affine map with s scaled by (alt - z)/alt. Marching z = 1, 2, ... max height (1 m steps;
heights are whole metres) with one nearest-neighbour warp of the height map per level, the highest
z with height(Q(z)) >= z is where the ray first meets a building: a *roof* if the building's height
there equals z, a *wall* if it is taller (the ray entered through the side). So a roof at height h
appears displaced radially outward by alt/(alt - h), and the walls on the sides facing the image
centre fill the gap, exactly as a pinhole sees them. Vehicles are vector rectangles drawn in frame
pixels on road/ground.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import cv2
import numpy as np

from localize.camera import body_to_map, map_to_body, metres_to_pixel, unit_offsets
from localize.formats import Camera, SemanticMap
from localize.taxonomy import IGNORE, UAV_CLASSES
from pipelines.synth.vehicles import vehicle_polygons

ROOF, WALL, U_GROUND, U_ROAD, U_VEG, U_WATER, VEHICLE = (UAV_CLASSES.index(c) for c in UAV_CLASSES)

#: world (map) class name -> UAV class name seen from above
WORLD_TO_UAV = {"building": "roof", "ground": "ground", "road": "road", "vegetation": "vegetation", "water": "water"}


def world_to_uav_lut(classes: Sequence[str]) -> np.ndarray:
    """(256,) uint8 LUT from a map's class ids to UAV class ids (unknown names -> 255)."""
    lut = np.full(256, IGNORE, np.uint8)
    for i, name in enumerate(classes):
        uav = WORLD_TO_UAV.get(name, name)
        if uav in UAV_CLASSES:
            lut[i] = UAV_CLASSES.index(uav)
    return lut


def frame_affine(camera: Camera, pose: Sequence[float], mpp: float, scale: float = 1.0) -> np.ndarray:
    """(2, 3) affine taking frame pixel (j, i) to fractional map pixel (col, row) of its ground point.

    ``scale`` multiplies the ground sampling distance: (alt - z)/alt gives the points the rays cross
    at height z. Built from :func:`localize.camera.unit_offsets`, ``body_to_map`` and
    ``metres_to_pixel`` at three pixels, so it follows the conventions by construction.
    """
    x, y, alt, yaw = (float(v) for v in pose)
    s = float(camera.meters_per_pixel(alt)) * scale
    u, v = unit_offsets(camera, rows=np.array([0, 0, 1]), cols=np.array([0, 1, 0]))
    X, Y = body_to_map(x, y, yaw, u * s, v * s)
    c, r = metres_to_pixel(X, Y, mpp)
    return np.array([[c[1] - c[0], c[2] - c[0], c[0]], [r[1] - r[0], r[2] - r[0], r[0]]], np.float64)


def map_points_to_frame(camera: Camera, pose: Sequence[float], X, Y) -> tuple[np.ndarray, np.ndarray]:
    """Map metres (X, Y) on the ground -> fractional frame pixel (row i, col j); inverse of the above."""
    x, y, alt, yaw = (float(v) for v in pose)
    s = float(camera.meters_per_pixel(alt))
    u, v = map_to_body(x, y, yaw, np.asarray(X, float), np.asarray(Y, float))
    return camera.height / 2.0 - 0.5 - v / s, u / s + camera.width / 2.0 - 0.5


def _vehicle_colours(n: int) -> np.ndarray:
    """Deterministic colour per vehicle index (white, silver, black, red, blue, ...)."""
    pal = np.array([[235, 235, 235], [180, 182, 185], [30, 30, 32], [150, 25, 25], [30, 50, 120],
                    [200, 200, 195], [90, 90, 95], [210, 180, 40]], np.uint8)
    idx = (np.arange(n) * 2654435761 % 2**32) % len(pal)
    return pal[idx]


class Renderer:
    """Renders frames over one world; keeps the per-world lookups so each frame costs only warps.

    Parameters
    ----------
    world_map : SemanticMap (WORLD_CLASSES or SAT_CLASSES names)
    camera : Camera of the frames
    heights : optional (H, W) building heights in metres (rounded up to whole metres, <= 255);
        without it buildings are flat roofs (no walls)
    rgb : optional (H, W, 3) uint8 RGB map aligned with ``world_map`` (for RGB frames)
    vehicles : optional (N, 5) vehicle table (see :mod:`pipelines.synth.vehicles`)
    """

    def __init__(self, world_map: SemanticMap, camera: Camera, heights: Optional[np.ndarray] = None,
                 rgb: Optional[np.ndarray] = None, vehicles: Optional[np.ndarray] = None):
        self.map, self.camera = world_map, camera
        self.mpp = float(world_map.meters_per_pixel)
        self.uav_labels = world_to_uav_lut(world_map.classes)[world_map.labels]
        if heights is not None:
            if heights.shape != world_map.labels.shape:
                raise ValueError(f"heights shape {heights.shape} != map shape {world_map.labels.shape}")
            heights = np.clip(np.ceil(np.asarray(heights, np.float32)), 0, 255).astype(np.uint8)
            if heights.max() == 0:
                heights = None
        self.heights = heights
        self.hmax = int(heights.max()) if heights is not None else 0
        if rgb is not None and rgb.shape[:2] != world_map.labels.shape:
            raise ValueError(f"rgb map shape {rgb.shape[:2]} != map shape {world_map.labels.shape}")
        self.rgb = rgb
        self.vehicles = np.zeros((0, 5)) if vehicles is None else np.asarray(vehicles, float).reshape(-1, 5)
        self._vpoly = vehicle_polygons(self.vehicles)
        self._vcol = _vehicle_colours(len(self.vehicles))
        jj, ii = np.meshgrid(np.arange(camera.width, dtype=np.float32), np.arange(camera.height, dtype=np.float32))
        self._jj, self._ii = jj, ii
        self._dsize = (camera.width, camera.height)
        r = np.hypot(jj + 0.5 - camera.width / 2, ii + 0.5 - camera.height / 2) / (0.5 * math.hypot(camera.width, camera.height))
        self._vignette = (1.0 - 0.25 * r**2).astype(np.float32)[..., None]

    # ------------------------------------------------------------------ geometry passes
    def _building_pass(self, pose, M0: np.ndarray):
        """Per pixel: hit level (uint8, 0 = no building), wall mask, and the map coords of the hit."""
        alt = float(pose[2])
        h0 = cv2.warpAffine(self.heights, M0, self._dsize, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        zmax = int(h0.max())
        if zmax == 0:
            return None
        if alt <= self.hmax + 1.0:
            raise ValueError(f"altitude {alt:.1f} m is not above the tallest building ({self.hmax} m) + 1 m")
        lvl = np.zeros(self._dsize[::-1], np.uint8)
        for z in range(1, zmax + 1):
            Mz = frame_affine(self.camera, pose, self.mpp, (alt - z) / alt)
            hz = cv2.warpAffine(self.heights, Mz, self._dsize, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            m = cv2.compare(hz, z, cv2.CMP_GE)  # 255 where the ray at height z is inside a building
            cv2.max(lvl, cv2.bitwise_and(m, z), dst=lvl)
        # map coordinates of the hit point Q(lvl) = C + (G - C)(alt - lvl)/alt, in map pixels
        k = (alt - lvl.astype(np.float32)) / alt
        gx = (M0[0, 0] * self._jj + M0[0, 1] * self._ii + M0[0, 2]).astype(np.float32)
        gy = (M0[1, 0] * self._jj + M0[1, 1] * self._ii + M0[1, 2]).astype(np.float32)
        cx, cy = metres_to_pixel(float(pose[0]), float(pose[1]), self.mpp)
        qx = (cx + (gx - cx) * k).astype(np.float32)
        qy = (cy + (gy - cy) * k).astype(np.float32)
        hq = cv2.remap(self.heights, qx, qy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        hit = lvl > 0
        wall = hit & (hq > lvl)
        return lvl, hit, wall, qx, qy, hq, (gx - cx, gy - cy)

    def _vehicles_in_view(self, pose):
        """Indices and frame-pixel polygons (K, 4, 2 as (j, i)) of the vehicles in the footprint."""
        if len(self.vehicles) == 0:
            return np.zeros(0, int), np.zeros((0, 4, 2))
        s = float(self.camera.meters_per_pixel(pose[2]))
        rad = 0.5 * math.hypot(self.camera.width, self.camera.height) * s + 15.0
        d = np.hypot(self.vehicles[:, 0] - pose[0], self.vehicles[:, 1] - pose[1])
        idx = np.nonzero(d < rad)[0]
        P = self._vpoly[idx]
        i, j = map_points_to_frame(self.camera, pose, P[..., 0], P[..., 1])
        return idx, np.stack([j, i], -1)

    # ------------------------------------------------------------------ public
    def render(self, pose: Sequence[float], with_rgb: bool = True, rng: Optional[np.random.Generator] = None):
        """Render one frame.

        Parameters
        ----------
        pose : (x, y, alt, yaw) metres / radians (map frame)
        with_rgb : also render the RGB frame (needs an RGB map)
        rng : numpy Generator for the RGB sensor noise (None: no noise)

        Returns
        -------
        labels : (H, W) uint8 UAV class ids, 255 outside the map
        rgb : (H, W, 3) uint8 or None
        """
        pose = tuple(float(v) for v in pose)
        if not pose[2] > 0:
            raise ValueError(f"altitude {pose[2]!r} m, expected > 0")
        M0 = frame_affine(self.camera, pose, self.mpp)
        flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
        lab = cv2.warpAffine(self.uav_labels, M0, self._dsize, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=IGNORE)
        bp = self._building_pass(pose, M0) if self.heights is not None else None
        if bp is not None:
            lvl, hit, wall, qx, qy, hq, radial = bp
            lab[hit] = ROOF
            lab[wall] = WALL
        vidx, vpolys = self._vehicles_in_view(pose)
        if len(vidx):
            vm = np.zeros_like(lab)
            cv2.fillPoly(vm, [np.round(p * 16).astype(np.int32) for p in vpolys], 1, lineType=cv2.LINE_8, shift=4)
            lab[(vm > 0) & ((lab == U_ROAD) | (lab == U_GROUND))] = VEHICLE
        rgb = None
        if with_rgb and self.rgb is not None:
            rgb = self._rgb(pose, M0, lab, bp, vidx, vpolys, rng)
        return lab, rgb

    def labels(self, pose: Sequence[float]) -> np.ndarray:
        """(H, W) uint8 UAV label frame at ``pose`` (no RGB)."""
        return self.render(pose, with_rgb=False)[0]

    def _rgb(self, pose, M0, lab, bp, vidx, vpolys, rng) -> np.ndarray:
        img = cv2.warpAffine(self.rgb, M0, self._dsize, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        if bp is not None:
            lvl, hit, wall, qx, qy, hq, (rx, ry) = bp
            top = cv2.remap(self.rgb, qx, qy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            img[hit] = top[hit]
            if wall.any():
                # walls: the roof edge's colour, shaded by how the face (towards the camera) meets the sun
                ang = np.arctan2(-rx[wall], ry[wall])  # azimuth of the face normal (towards nadir)
                z_rel = lvl[wall].astype(np.float32) / np.maximum(hq[wall], 1).astype(np.float32)
                shade = 0.45 + 0.2 * np.cos(ang - 0.8) + 0.2 * z_rel
                img[wall] = np.clip(top[wall].astype(np.float32) * shade[:, None] + 25, 0, 255).astype(np.uint8)
        if len(vidx):
            car = img.copy()
            for k, poly in zip(vidx, vpolys):
                cv2.fillPoly(car, [np.round(poly * 16).astype(np.int32)], tuple(int(c) for c in self._vcol[k]),
                             lineType=cv2.LINE_8, shift=4)
            sel = lab == VEHICLE
            img[sel] = car[sel]
        if rng is not None:
            f = img.astype(np.float32) * self._vignette * float(rng.uniform(0.9, 1.1))
            f += rng.normal(0.0, 3.0, f.shape).astype(np.float32)
            img = np.clip(f, 0, 255).astype(np.uint8)
        return img


def render_frame(world_map: SemanticMap, camera: Camera, pose: Sequence[float], heights=None, rgb=None,
                 vehicles=None, rng: Optional[np.random.Generator] = None):
    """One-shot :meth:`Renderer.render`: returns (labels (H, W) uint8, rgb (H, W, 3) uint8 or None)."""
    return Renderer(world_map, camera, heights, rgb, vehicles).render(pose, with_rgb=rgb is not None, rng=rng)
