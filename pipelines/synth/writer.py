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

Everything is rendered into a scratch folder inside ``out_dir`` and moved into place when the flight is
complete (``labels/`` and ``rgb/`` replace the earlier ones whole), so frames always match the
telemetry, and a write that fails or is interrupted leaves the earlier flight as it was.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import yaml

from localize.formats import (Camera, SemanticMap, Telemetry, Trajectory, atomic_write_text, frame_name,
                              write_camera, write_gt, write_label_frame, write_map, write_png, write_staged,
                              write_telemetry)
from localize.taxonomy import IGNORE, UAV_CLASSES, colorize
from pipelines.synth.noise import as_seg_noise
from pipelines.synth.render import Renderer
from pipelines.video import VideoFileWriter


def write_flight(out_dir, world_map: SemanticMap, camera: Camera, gt: Trajectory, tel: Telemetry,
                 heights: Optional[np.ndarray] = None, rgb_map: Optional[np.ndarray] = None,
                 vehicles: Optional[np.ndarray] = None, seg_noise=None, rng: Optional[np.random.Generator] = None,
                 localizer_map: Optional[SemanticMap] = None, rgb_frames: bool = True, video: bool = True,
                 meta: Optional[dict] = None, progress: bool = True, map_extra: Optional[dict] = None) -> Path:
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
    map_extra : extra keys for map.yaml (e.g. the source's ``source`` and ``attribution``)

    Returns
    -------
    Path of the folder
    """
    from tqdm import tqdm

    out = Path(out_dir)
    if len(gt) != len(tel):
        raise ValueError(f"gt has {len(gt)} frames but telemetry {len(tel)} rows, expected the same")
    if video and (camera.width % 2 or camera.height % 2):
        raise ValueError(f"{out / 'video.mp4'}: a {camera.width} x {camera.height} camera: the mp4v video needs an even "
                         "width and height (OpenCV would crop it off the label frames' grid); expected an even size, "
                         "or no video (swapf synth flight --no-video)")
    rng = np.random.default_rng(0) if rng is None else rng
    seg = as_seg_noise(seg_noise)
    renderer = Renderer(world_map, camera, heights, rgb_map, vehicles)
    want_rgb = rgb_map is not None
    rgb_rng = rng.spawn(1)[0] if want_rgb else None  # its own stream: drawing it leaves rng untouched
    fps = 1.0 / float(np.median(np.diff(tel.t))) if len(tel) > 1 else 1.0

    def write(stage: Path) -> None:
        (stage / "labels").mkdir()
        vid = VideoFileWriter(stage / "video.mp4", (camera.width, camera.height), fps) if video else None
        ok = False
        try:
            poses = gt.poses
            for k in tqdm(range(len(gt)), desc=f"flight {out.name}", unit="frame", disable=not progress):
                try:
                    lab, img = renderer.render(poses[k], with_rgb=want_rgb, rng=rgb_rng)
                except ValueError as e:  # a frame below a building in view: which frame, and what to change
                    raise ValueError(f"frame {int(gt.frame[k])}: {e}; expected a higher altitude (or lower "
                                     "buildings); nothing was written") from None
                if seg is not None:
                    lab = seg.apply(lab, rng)
                f = int(gt.frame[k])
                write_label_frame(stage / "labels", f, lab)
                if want_rgb and rgb_frames:
                    write_png(stage / "rgb" / frame_name(f), img)
                if vid is not None:
                    vid.write((img if img is not None else colorize(lab, UAV_CLASSES))[..., ::-1])  # BGR
            ok = True
        finally:
            if vid is not None:
                vid.close(ok)
        write_telemetry(stage / "telemetry.csv", tel)
        write_gt(stage / "gt.csv", gt)
        write_camera(stage / "camera.yaml", camera)
        write_map(stage / "map.png", localizer_map if localizer_map is not None else world_map, extra=map_extra)
        if rgb_map is not None:
            write_png(stage / "map_rgb.png", rgb_map)
        info = {"frames": len(gt), "telemetry_row_convention": "row k = motion from frame k to frame k+1",
                "label_classes": {i: c for i, c in enumerate(UAV_CLASSES)} | {IGNORE: "unknown"},  # labels/ ids
                "seg_noise": None if seg is None else {k: float(v) for k, v in seg.__dict__.items()}}
        info.update(meta or {})
        atomic_write_text(stage / "flight.yaml", yaml.safe_dump(info, sort_keys=False))

    out.mkdir(parents=True, exist_ok=True)
    # rendered into a scratch folder and moved into place at the end: a render that fails or is
    # interrupted half-way leaves the earlier flight as it was, not its telemetry beside new frames;
    # an earlier write's outputs that this one does not make would describe another flight
    write_staged(out, write, stale=("labels", "rgb", "video.mp4", "map_rgb.png"), markers=("flight.yaml", "telemetry.csv"))
    return out
