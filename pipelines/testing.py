"""Small builders for the pipeline's tests and benchmarks: tiny checkpoints and tiny videos.

Nothing here is downloaded: the tiny models come from ``configs/seg/*tiny*`` (untrained, seeded).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TINY_CONFIGS = {
    "segformer": ROOT / "configs" / "seg" / "segformer_tiny_toy3-64.yaml",
    "unet": ROOT / "configs" / "seg" / "unet_tiny_toy3-64.yaml",
}

#: tiny ``model`` sections (build in milliseconds, no download) for model-level tests
TINY_SEGFORMER = {"name": "segformer_b0", "segformer": {"hidden_sizes": [8, 8, 16, 16], "depths": [1, 1, 1, 1],
                                                         "num_attention_heads": [1, 1, 1, 1], "decoder_hidden_size": 16}}
TINY_UNET = {"name": "unet", "encoder": "mobilenet_v2", "encoder_depth": 3, "decoder_channels": [16, 16, 16]}


def tiny_seg_config(model: dict, classes: Sequence[str] = ("a", "b", "c")):
    """A minimal :class:`seg.config.SegConfig` around a ``model`` section (defaults elsewhere)."""
    from localize.schema import from_dict
    from seg.config import SegConfig

    return from_dict(SegConfig, {"run": "t", "classes": list(classes), "model": model})


def tiny_checkpoint(out_dir: str | Path, classes: Sequence[str], kind: str = "segformer", seed: int = 0,
                    run: Optional[str] = None, config: Optional[str | Path] = None) -> Path:
    """Write an untrained tiny checkpoint folder for ``classes``; returns the folder.

    ``config`` defaults to the tiny config of ``kind`` (segformer or unet); weights are seeded.
    """
    import torch

    from seg.checkpoint import save_run
    from seg.config import load_seg_config
    from seg.models import build_model

    cfg_path = Path(config) if config else TINY_CONFIGS[kind]
    run = run or f"tiny_{kind}_{len(classes)}"
    names = ", ".join(classes)
    cfg = load_seg_config(str(cfg_path), [f"classes=[{names}]", f"model.num_labels={len(classes)}",
                                          f"run={run}", f"out_dir={Path(out_dir)}"])
    torch.manual_seed(seed)
    model = build_model(cfg.model, cfg.classes).eval()
    return save_run(model, cfg, cfg.run_dir, {"note": "untrained tiny model for tests"})


def city_flight(out_dir: str | Path, city_px: int, frames: int, frame_px: int, altitude: float, speed: float,
                city_seed: int = 3, video: bool = True) -> Path:
    """A seeded flight folder (labels, telemetry, gt, camera, map; the video too with ``video``) over a
    square synthetic city of ``city_px`` 1 m pixels, seen by a square ``frame_px`` 60 deg camera."""
    from localize.formats import Camera
    from pipelines.synth import make_city, make_flight, write_flight

    city = make_city(city_px, city_px, 1.0, seed=city_seed)
    cam = Camera(frame_px, frame_px, 60.0)
    gt, tel = make_flight(city.map, frames, seed=1, altitude=altitude, camera=cam, speed=speed)
    return write_flight(out_dir, city.map, cam, gt, tel, heights=city.heights, rgb_map=city.rgb if video else None,
                        rgb_frames=False, video=video, progress=False)


def write_video(path: str | Path, frames: np.ndarray, fps: float = 5.0, fourcc: str = "mp4v") -> Path:
    """Write (T, H, W, 3) uint8 RGB frames as a video with OpenCV (mp4v or MJPG)."""
    import cv2

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    T, H, W = frames.shape[:3]
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*fourcc), float(fps), (W, H))
    if not w.isOpened():
        raise OSError(f"{p}: OpenCV cannot open a {fourcc} writer")
    for f in frames:
        w.write(np.ascontiguousarray(f[..., ::-1]))
    w.release()
    return p


def random_frames(n: int, height: int, width: int, seed: int = 0, block: int = 8) -> np.ndarray:
    """(n, H, W, 3) uint8 blocky random frames (compress well, survive mp4 without becoming flat)."""
    import cv2

    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (n, max(1, height // block), max(1, width // block), 3), dtype=np.uint8)
    return np.stack([cv2.resize(s, (width, height), interpolation=cv2.INTER_NEAREST) for s in small])


def damage_file(path: str | Path, start_fraction: float, end_fraction: float, keep_tail: int = 0) -> None:
    """Zero the bytes of ``path`` from ``start_fraction`` to ``end_fraction`` of its payload.

    ``keep_tail`` bytes at the end are kept (e.g. an mp4's index, so the file still opens).
    """
    p = Path(path)
    data = bytearray(p.read_bytes())
    n = len(data) - keep_tail
    a, b = int(n * start_fraction), int(n * end_fraction)
    data[a:b] = bytes(b - a)
    p.write_bytes(bytes(data))


def mp4_index_offset(path: str | Path) -> int:
    """Byte offset of the 'moov' box of an mp4 (its index), or -1."""
    data = Path(path).read_bytes()
    i = data.find(b"moov")
    return i - 4 if i >= 4 else -1
