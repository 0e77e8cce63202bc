"""Contact sheet: the map with the ground-truth track and footprints, and a few RGB + label frames.

One PNG that shows at a glance whether a flight looks like what a UAV would see.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from localize.camera import body_to_map
from localize.formats import (Camera, SemanticMap, Trajectory, atomic_write_bytes, frame_name, list_label_frames,
                              read_camera, read_gt, read_image_rgb, read_label_frame, read_map)
from localize.taxonomy import COLORS, UAV_CLASSES, colorize


def _footprint(camera: Camera, pose) -> np.ndarray:
    """(5, 2) closed footprint polygon in map metres."""
    s = float(camera.meters_per_pixel(pose[2]))
    hw, hh = camera.width / 2 * s, camera.height / 2 * s
    u = np.array([-hw, hw, hw, -hw, -hw])
    v = np.array([hh, hh, -hh, -hh, hh])
    X, Y = body_to_map(pose[0], pose[1], pose[3], u, v)
    return np.stack([X, Y], 1)


def contact_sheet(out_png, world_map: SemanticMap, gt: Trajectory, labels: Sequence[np.ndarray],
                  rgb_frames: Optional[Sequence[np.ndarray]] = None, indices: Optional[Sequence[int]] = None,
                  camera: Optional[Camera] = None, title: str = "", dpi: int = 70) -> Path:
    """Write a contact sheet PNG.

    Parameters
    ----------
    out_png : output path (written atomically)
    world_map : the map (colourized with localize.taxonomy.colorize)
    gt : the ground-truth track (drawn on the map, start marked)
    labels : label frames (UAV class ids) for ``indices`` (one per index)
    rgb_frames : matching RGB frames, or None
    indices : frame indices of ``labels`` in ``gt`` (default 0..len(labels)-1)
    camera : when given, the frames' footprints are drawn on the map
    """
    from matplotlib.figure import Figure  # not pyplot: a notebook's backend and figures are left alone
    from matplotlib.patches import Patch

    n = len(labels)
    indices = list(range(n)) if indices is None else list(indices)
    mpp = world_map.meters_per_pixel
    Wm, Hm = world_map.extent_m
    # the frames as one mosaic: RGB row over label row, one column per frame, white gutters
    gut = 8
    tiles = []
    for k in range(n):
        col = [np.asarray(rgb_frames[k])] if rgb_frames is not None else []
        col.append(colorize(labels[k], UAV_CLASSES))
        h, w = col[0].shape[:2]
        sep = np.full((gut, w, 3), 255, np.uint8)
        stack = [col[0]] + [x for c in col[1:] for x in (sep, c)]
        tiles.append(np.concatenate(stack, 0))
        tiles.append(np.full((tiles[-1].shape[0], gut, 3), 255, np.uint8))
    mosaic = np.concatenate(tiles[:-1], 1) if tiles else np.full((10, 10, 3), 255, np.uint8)
    fig_w = 12.0
    map_h = fig_w * Hm / Wm
    mos_h = fig_w * mosaic.shape[0] / mosaic.shape[1]
    fig = Figure(figsize=(fig_w, map_h + mos_h + 1.2), dpi=dpi)
    tot = map_h + mos_h + 1.2
    ax = fig.add_axes([0.06, (mos_h + 0.9) / tot, 0.92, (map_h - 0.1) / tot])
    axm = fig.add_axes([0.0, 0.45 / tot, 1.0, mos_h / tot])
    axm.imshow(mosaic, interpolation="nearest")
    axm.set_axis_off()
    ax.imshow(colorize(world_map.labels, world_map.classes), extent=(0, Wm, Hm, 0), interpolation="nearest")
    ax.plot(gt.x, gt.y, "-", color="white", lw=2.2)
    ax.plot(gt.x, gt.y, "-", color="black", lw=1.0)
    ax.plot(gt.x[0], gt.y[0], "o", color="lime", ms=8, mec="black")
    for k, idx in enumerate(indices):
        pose = gt.poses[idx]
        if camera is not None:
            fp = _footprint(camera, pose)
            ax.plot(fp[:, 0], fp[:, 1], "-", color="red", lw=1.2)
            ax.plot(*np.mean(fp[:2], 0), "^", color="red", ms=6)  # the image's top edge (forward)
        ax.annotate(f"{int(gt.frame[idx])}", (pose[0], pose[1]), color="white", fontsize=9, ha="center",
                    bbox=dict(boxstyle="round,pad=0.15", fc="black", alpha=0.6, lw=0))
    ax.set_xlim(0, Wm)
    ax.set_ylim(Hm, 0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"map {world_map.labels.shape[1]}x{world_map.labels.shape[0]} px, {mpp:g} m/px; track of {len(gt)} frames")
    handles = [Patch(fc=np.array(COLORS[c]) / 255, ec="black", label=c) for c in world_map.classes if c in COLORS]
    ax.legend(handles=handles, loc="lower right", fontsize=8, framealpha=0.8)
    fw = labels[0].shape[1] if n else 1
    for k, idx in enumerate(indices):
        pose = gt.poses[idx]
        axm.text(k * (fw + gut) + fw / 2, -4, f"frame {int(gt.frame[idx])}: alt {pose[2]:.0f} m, yaw {np.degrees(pose[3]):.0f} deg",
                 ha="center", va="bottom", fontsize=9)
    uav_handles = [Patch(fc=np.array(COLORS[c]) / 255, ec="black", label=c) for c in UAV_CLASSES]
    fig.legend(handles=uav_handles, loc="lower center", ncol=len(UAV_CLASSES), fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(out_png, buf.getvalue())
    return Path(out_png)


def contact_sheet_from_flight(flight_dir, out_png=None, n: int = 4) -> Path:
    """Contact sheet of a flight folder written by ``write_flight`` (``n`` evenly spaced frames)."""
    d = Path(flight_dir)
    smap = read_map(d / "map.png")
    gt = read_gt(d / "gt.csv")
    cam = read_camera(d / "camera.yaml")
    frames = list_label_frames(d / "labels")
    idx = np.unique(np.linspace(0, len(gt) - 1, max(1, n)).round().astype(int))
    labels = [read_label_frame(frames[int(gt.frame[i])], len(UAV_CLASSES)) for i in idx]
    rgb = None
    if (d / "rgb").is_dir():
        rgb = [read_image_rgb(d / "rgb" / frame_name(int(gt.frame[i]))) for i in idx]
    return contact_sheet(out_png or d / "contact_sheet.png", smap, gt, labels, rgb, idx, cam, title=f"{d.name}")
