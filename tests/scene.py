"""Tiny synthetic scenes for the localizer tests: a block map, nadir rendering, a straight flight.

Kept independent of pipelines.synth so that the filter's tests isolate the filter.
"""

from __future__ import annotations

import numpy as np

from localize.camera import body_to_map, unit_offsets
from localize.formats import Camera, SemanticMap, Telemetry, Trajectory
from localize.taxonomy import IGNORE, UAV_CLASSES, WORLD_CLASSES

# world class -> UAV class (nadir, no walls): building->roof, others keep their names
WORLD_TO_UAV = np.full(256, IGNORE, np.uint8)
for i, name in enumerate(WORLD_CLASSES):
    WORLD_TO_UAV[i] = UAV_CLASSES.index("roof" if name == "building" else name)


def block_map(h: int = 600, w: int = 800, mpp: float = 1.0, seed: int = 0, n_blocks: int = 220) -> SemanticMap:
    """Ground with random roads (lines), buildings and vegetation (rectangles): a non-repetitive map."""
    import cv2

    rng = np.random.default_rng(seed)
    lab = np.full((h, w), WORLD_CLASSES.index("ground"), np.uint8)
    for _ in range(max(4, (h + w) // 120)):
        p1 = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        p2 = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.line(lab, p1, p2, WORLD_CLASSES.index("road"), int(rng.integers(6, 14)))
    for _ in range(n_blocks):
        cls = WORLD_CLASSES.index("building") if rng.random() < 0.65 else WORLD_CLASSES.index("vegetation")
        cx, cy = rng.integers(0, w), rng.integers(0, h)
        bw, bh = rng.integers(8, 40, 2)
        ang = float(rng.uniform(0, 180))
        box = cv2.boxPoints(((float(cx), float(cy)), (float(bw), float(bh)), ang)).astype(np.int32)
        cv2.fillPoly(lab, [box], int(cls))
    return SemanticMap(lab, mpp, WORLD_CLASSES)


def render(smap: SemanticMap, cam: Camera, pose) -> np.ndarray:
    """UAV label frame (H, W) uint8 seen from pose (x, y, alt, yaw): nearest map pixel, 255 off the map."""
    x, y, alt, yaw = pose
    u, v = unit_offsets(cam)
    s = float(cam.meters_per_pixel(alt))
    X, Y = body_to_map(x, y, yaw, u * s, v * s)
    c = np.floor(X / smap.meters_per_pixel).astype(int)
    r = np.floor(Y / smap.meters_per_pixel).astype(int)
    h, w = smap.labels.shape
    ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    out = np.full(c.shape, IGNORE, np.uint8)
    out[ok] = WORLD_TO_UAV[smap.labels[r[ok], c[ok]]]
    return out


def straight_flight(x0, y0, yaw0, n, speed=10.0, yaw_rate=0.0, alt=200.0, dt=1.0):
    """Ground truth and noise-free telemetry (row k = motion k -> k+1) of a constant-rate flight."""
    from localize.camera import integrate_odometry

    vx = np.full(n, speed)
    vy = np.zeros(n)
    wr = np.full(n, yaw_rate)
    dts = np.full(n - 1, dt)
    xs, ys, ws = integrate_odometry(x0, y0, yaw0, vx, vy, wr, dts)
    frames = np.arange(n)
    t = frames * dt
    gt = Trajectory(frames, xs, ys, np.full(n, alt), (ws + np.pi) % (2 * np.pi) - np.pi)
    tel = Telemetry(frames, t, vx, vy, wr, np.full(n, alt), None)
    return gt, tel


def write_confusion(path, right: float, classes=UAV_CLASSES) -> None:
    """A seg checkpoint's ``confusion.csv`` (rows true, columns predicted) in which every class's
    predictions are right ``right`` of the time plus their share of the rest, spread evenly."""
    n = len(classes)
    cm = np.eye(n) * 100 * right + 100 * (1 - right) / n
    rows = ["truth\\pred," + ",".join(classes)] + [c + "," + ",".join(f"{v:g}" for v in r) for c, r in zip(classes, cm)]
    path.write_text("\n".join(rows) + "\n")
