"""Write a synthetic flight folder in the swapf formats (what ``swapf localize`` reads).

Layout of ``out_dir``::

    labels/000000.png ...   UAV label frames (uint8 UAV_CLASSES ids, 255 = unknown)
    rgb/000000.png ...      RGB frames (when an RGB map is given and rgb frames are asked for)
    video.mp4               the RGB frames (or the colourized labels), OpenCV mp4v
    telemetry.csv           frame,t,vx,vy,yaw_rate[,alt][,yaw]; row k = motion from frame k to k+1
    gt.csv                  frame,x,y,alt,yaw
    camera.yaml             width, height, hfov_deg
    map.png + map.yaml      the semantic map the localizer should use (world classes, water kept)
    map_rgb.png             the RGB map, when there is one
    flight.yaml             how the flight was made (seed, options), for provenance, and label_classes:
                            what the ids in labels/ mean

Every file is written atomically (temporary file + rename); stale frames of an earlier, longer run
in ``labels/`` and ``rgb/`` are removed so frames always match the telemetry.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Optional

import numpy as np
import yaml

from localize.formats import (Camera, SemanticMap, Telemetry, Trajectory, atomic_write_text, frame_name,
                              write_camera, write_gt, write_label_frame, write_map, write_png, write_telemetry)
from localize.taxonomy import IGNORE, UAV_CLASSES, colorize
from pipelines.synth.noise import as_seg_noise
from pipelines.synth.render import Renderer


def clear_stale(folder: Path, keep: set[str]) -> None:
    """Delete the numbered PNGs in ``folder`` that are not in ``keep`` (an earlier, longer write's)."""
    if folder.is_dir():
        for p in folder.iterdir():
            if p.suffix == ".png" and p.stem.isdigit() and p.name not in keep:
                p.unlink()
        if not keep and not any(folder.iterdir()):  # no such frames any more: no folder saying there are
            folder.rmdir()


class _Video:
    """mp4v video written to a temporary name in the same folder, renamed on close."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float):
        import cv2

        self.path = path
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp.mp4")
        os.close(fd)
        self.tmp = Path(tmp)
        self.w = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), size)
        if not self.w.isOpened():
            self.tmp.unlink(missing_ok=True)
            raise OSError(f"{path}: OpenCV cannot open an mp4v video writer")

    def write(self, rgb: np.ndarray) -> None:
        self.w.write(np.ascontiguousarray(rgb[..., ::-1]))

    def close(self, ok: bool) -> None:
        self.w.release()
        if ok:
            os.chmod(self.tmp, 0o644)  # mkstemp makes it private; the flight's other files are 0644
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def write_flight(out_dir, world_map: SemanticMap, camera: Camera, gt: Trajectory, tel: Telemetry,
                 heights: Optional[np.ndarray] = None, rgb_map: Optional[np.ndarray] = None,
                 vehicles: Optional[np.ndarray] = None, seg_noise=None, rng: Optional[np.random.Generator] = None,
                 localizer_map: Optional[SemanticMap] = None, rgb_frames: bool = True, video: bool = True,
                 meta: Optional[dict] = None, progress: bool = True) -> Path:
    """Render and write a flight folder (layout in the module docstring).

    Parameters
    ----------
    out_dir : folder to write (created)
    world_map, heights, rgb_map, vehicles : the world the frames are rendered from
    camera, gt, tel : the camera, ground truth and telemetry (see :func:`pipelines.synth.make_flight`)
    seg_noise : None, a preset name or a SegNoise applied to the written label frames
    rng : numpy Generator for the label noise (default: default_rng(0)); the RGB sensor noise draws from a
        child stream spawned from it, so the labels are the same with or without an RGB map
    localizer_map : the map written as map.png (default: ``world_map``; pass a changed map to
        simulate an outdated map)
    rgb_frames : write rgb/ frames (needs ``rgb_map``); video : write video.mp4
    meta : extra provenance written to flight.yaml
    progress : show a tqdm progress bar

    Returns
    -------
    Path of the folder
    """
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if len(gt) != len(tel):
        raise ValueError(f"gt has {len(gt)} frames but telemetry {len(tel)} rows, expected the same")
    rng = np.random.default_rng(0) if rng is None else rng
    seg = as_seg_noise(seg_noise)
    renderer = Renderer(world_map, camera, heights, rgb_map, vehicles)
    want_rgb = rgb_map is not None
    rgb_rng = rng.spawn(1)[0] if want_rgb else None  # its own stream: drawing it leaves rng untouched
    names = {frame_name(int(f)) for f in gt.frame}
    clear_stale(out / "labels", names)
    clear_stale(out / "rgb", names if (want_rgb and rgb_frames) else set())
    fps = 1.0 / float(np.median(np.diff(tel.t))) if len(tel) > 1 else 1.0
    vid = _Video(out / "video.mp4", (camera.width, camera.height), fps) if video else None
    ok = False
    try:
        poses = gt.poses
        for k in tqdm(range(len(gt)), desc=f"flight {out.name}", unit="frame", disable=not progress):
            lab, img = renderer.render(poses[k], with_rgb=want_rgb, rng=rgb_rng)
            if seg is not None:
                lab = seg.apply(lab, rng)
            f = int(gt.frame[k])
            write_label_frame(out / "labels", f, lab)
            if want_rgb and rgb_frames:
                write_png(out / "rgb" / frame_name(f), img)
            if vid is not None:
                vid.write(img if img is not None else colorize(lab, UAV_CLASSES))
        ok = True
    finally:
        if vid is not None:
            vid.close(ok)
    write_telemetry(out / "telemetry.csv", tel)
    write_gt(out / "gt.csv", gt)
    write_camera(out / "camera.yaml", camera)
    write_map(out / "map.png", localizer_map if localizer_map is not None else world_map)
    if rgb_map is not None:
        write_png(out / "map_rgb.png", rgb_map)
    # an earlier write's outputs that this one does not make would describe another flight
    stale = ([] if video else ["video.mp4"]) + ([] if rgb_map is not None else ["map_rgb.png"])
    for name in stale:
        (out / name).unlink(missing_ok=True)
    info = {"frames": len(gt), "telemetry_row_convention": "row k = motion from frame k to frame k+1",
            "label_classes": {i: c for i, c in enumerate(UAV_CLASSES)} | {IGNORE: "unknown"},  # labels/ ids
            "seg_noise": None if seg is None else {k: float(v) for k, v in seg.__dict__.items()}}
    info.update(meta or {})
    atomic_write_text(out / "flight.yaml", yaml.safe_dump(info, sort_keys=False))
    return out
