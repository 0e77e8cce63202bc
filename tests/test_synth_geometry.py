"""Rendering geometry: a marked map pixel lands where localize.camera's conventions put it."""

import math

import numpy as np
import pytest

from localize.camera import body_to_map, map_to_body, unit_offsets
from localize.formats import Camera, SemanticMap
from localize.taxonomy import UAV_CLASSES, WORLD_CLASSES
from pipelines.synth import Renderer, render_frame

ROAD_W, GROUND_W = WORLD_CLASSES.index("road"), WORLD_CLASSES.index("ground")
ROAD, ROOF, WALL, GROUND = (UAV_CLASSES.index(c) for c in ("road", "roof", "wall", "ground"))
CAM = Camera(64, 48, 60.0)  # non-square, so a width/height swap would show


def _marked_map(r, c, size=(200, 220), mpp=1.0):
    lab = np.full(size, GROUND_W, np.uint8)
    lab[r, c] = ROAD_W
    return SemanticMap(lab, mpp, WORLD_CLASSES)


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, 180.0, 33.0, -120.0, 271.0])
@pytest.mark.parametrize("alt", [20.0, 27.5])
def test_marked_pixel_lands_where_conventions_say(yaw_deg, alt):
    mpp = 1.0
    r, c = 97, 123
    smap = _marked_map(r, c)
    X, Y = (c + 0.5) * mpp, (r + 0.5) * mpp
    pose = (X - 4.3, Y + 2.9, alt, math.radians(yaw_deg))
    lab, _ = render_frame(smap, CAM, pose)
    s = float(CAM.meters_per_pixel(alt))
    u, v = map_to_body(pose[0], pose[1], pose[3], X, Y)
    i = CAM.height / 2 - 0.5 - v / s
    j = u / s + CAM.width / 2 - 0.5
    i0, j0 = int(round(i)), int(round(j))
    assert lab[i0, j0] == ROAD
    # every road pixel of the frame sees a ground point inside the marked map pixel
    ii, jj = np.nonzero(lab == ROAD)
    uu, vv = unit_offsets(CAM, ii, jj)
    gx, gy = body_to_map(pose[0], pose[1], pose[3], uu * s, vv * s)
    assert np.all(np.abs(gx - X) <= 0.5 * mpp + 1e-6) and np.all(np.abs(gy - Y) <= 0.5 * mpp + 1e-6)
    # and the pixels around it that see ground outside the marked pixel are ground
    assert (lab == ROAD).sum() <= math.ceil(mpp / s + 1) ** 2
    assert set(np.unique(lab)) <= {ROAD, GROUND}


@pytest.mark.parametrize("yaw_deg,offset,where", [
    (0.0, (6.0, 0.0), "right"),    # yaw 0: map right = image right
    (0.0, (0.0, -6.0), "up"),      # yaw 0: map up = image up (forward)
    (90.0, (6.0, 0.0), "up"),      # yaw 90: forward = map right
    (90.0, (0.0, 6.0), "right"),   # yaw 90: right = map down
    (180.0, (0.0, -6.0), "down"),  # yaw 180: map up is behind
    (-90.0, (6.0, 0.0), "down"),
])
def test_directions(yaw_deg, offset, where):
    r0, c0 = 100, 110
    X, Y = (c0 + 0.5) + offset[0], (r0 + 0.5) + offset[1]
    smap = _marked_map(int(Y), int(X))
    lab = Renderer(smap, CAM).labels(((c0 + 0.5), (r0 + 0.5), 25.0, math.radians(yaw_deg)))
    ii, jj = np.nonzero(lab == ROAD)
    assert len(ii) > 0
    di, dj = ii.mean() - (CAM.height / 2 - 0.5), jj.mean() - (CAM.width / 2 - 0.5)
    expect = {"right": (0, 1), "up": (-1, 0), "down": (1, 0)}[where]
    assert np.sign(round(di)) == expect[0] and np.sign(round(dj)) == expect[1]


def test_outside_map_is_ignore():
    smap = _marked_map(5, 5, size=(40, 40))
    lab = Renderer(smap, CAM).labels((2.0, 2.0, 30.0, 0.3))
    assert lab[0, 0] == 255 and lab[-1, -1] == GROUND


def test_perspective_roof_displacement_and_walls():
    """A 20 m block 40 m right of nadir, seen from 100 m: roof at 40*100/80 = 50 m, near wall between."""
    mpp = 0.25
    H = W = 800
    lab = np.full((H, W), GROUND_W, np.uint8)
    heights = np.zeros((H, W), np.uint8)
    cx, cy = 100.0, 100.0  # nadir (m)
    x0, x1 = cx + 35.0, cx + 45.0  # building spans u in [35, 45], v in [-5, 5]
    cols = slice(int(x0 / mpp), int(x1 / mpp))
    rows = slice(int((cy - 5) / mpp), int((cy + 5) / mpp))
    lab[rows, cols] = WORLD_CLASSES.index("building")
    heights[rows, cols] = 20
    smap = SemanticMap(lab, mpp, WORLD_CLASSES)
    cam = Camera(400, 400, 90.0)
    alt = 100.0
    out = Renderer(smap, cam, heights).labels((cx, cy, alt, 0.0))
    s = float(cam.meters_per_pixel(alt))
    row = int(round(cam.height / 2 - 0.5))  # v ~ 0

    def at(u):
        return out[row, int(round(u / s + cam.width / 2 - 0.5))]

    k = alt / (alt - 20.0)
    assert at(33.0) == GROUND                       # before the building's base
    for u in np.linspace(35.0 + 1, 35.0 * k - 1, 5):  # the near wall, between base and displaced roof edge
        assert at(u) == WALL, u
    for u in np.linspace(35.0 * k + 1, 45.0 * k - 1, 5):  # the roof, displaced outward by alt/(alt-h)
        assert at(u) == ROOF, u
    assert at(45.0 * k + 1.5) == GROUND             # beyond the displaced far edge
    # yaw must not matter for the nadir geometry: rotate the camera by 90 deg, the roof moves in the image
    out90 = Renderer(smap, cam, heights).labels((cx, cy, alt, math.pi / 2))
    col = int(round(cam.width / 2 - 0.5))
    assert out90[int(round(cam.height / 2 - 0.5 - 50.0 / s)), col] == ROOF  # forward = map right
    # a building under the nadir shows no walls
    lab2 = np.full((H, W), GROUND_W, np.uint8)
    h2 = np.zeros((H, W), np.uint8)
    lab2[360:440, 360:440] = 0
    h2[360:440, 360:440] = 30
    out2 = Renderer(SemanticMap(lab2, mpp, WORLD_CLASSES), cam, h2).labels((100.0, 100.0, alt, 0.7))
    assert (out2 == WALL).sum() == 0 and (out2 == ROOF).sum() > 0
