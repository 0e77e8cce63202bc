"""Benchmark: ``swapf segment-video`` frames/s at 512 x 512, onnxruntime vs PyTorch eager, same run.

Command (results in benchmarks/results/pipeline_segment_video.md)::

    .venv/bin/python benchmarks/pipeline_segment_video.py [--frames 48] [--threads 2]

A 512 x 512 video is rendered over Dubai tile 8 (the demo's renderer), then segmented end to end
(decode, resize, batched inference, argmax, PNG writing) by ``segment_video`` with each backend (and
PyTorch eager with the decode head fused as in the export), one after the other in the same process,
on the same frames. Models: the demo checkpoint as trained
(SegFormer-B0 at its trained ``input_scale``, 0.25: the net runs at 128 px) when it exists, and SegFormer-B0 at full
resolution (``input_scale`` 1.0, seeded untrained weights: the speed does not depend on the values).
The ONNX export is done before timing (it is cached in the checkpoint folder). The machine's load
average is printed: the 2 cores are shared.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import torch  # noqa: E402,F401  (first, as `swapf segment-video` does: OpenMP keeps torch's default wait policy)
from _machine import describe  # noqa: E402

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")

DEMO_CKPT = ROOT / "checkpoints" / "segformer_b0_dubai-uav7-256_demo"
SEG_CONFIG = ROOT / "configs" / "pipeline" / "segformer_b0_dubai-uav7-256_demo.yaml"


def make_video(path: Path, n: int, size: int = 512) -> Path:
    import numpy as np

    from localize.formats import Camera
    from pipelines.synth import Renderer, building_heights, load_dubai_tile8, make_flight
    from pipelines.testing import write_video

    world, rgb = load_dubai_tile8()
    cam = Camera(size, size, 60.0)
    gt, _ = make_flight(world, n, seed=5, altitude=200.0, camera=cam)
    r = Renderer(world, cam, building_heights(world, np.random.default_rng(0)), rgb)
    rng = np.random.default_rng(0)
    frames = np.stack([r.render(p, with_rgb=True, rng=rng)[1] for p in gt.poses])
    return write_video(path, frames, fps=1.0)


def full_res_checkpoint(out: Path) -> Path:
    """SegFormer-B0 (MiT-b0 sizes) at input_scale 1.0, seeded untrained weights."""
    import torch

    from localize.taxonomy import UAV_CLASSES
    from seg.checkpoint import save_run
    from seg.config import load_seg_config
    from seg.models import build_model

    cfg = load_seg_config(str(SEG_CONFIG), ["model.input_scale=1.0", "run=segformer_b0_fullres_bench", f"out_dir={out}"])
    torch.manual_seed(0)
    return save_run(build_model(cfg.model, UAV_CLASSES).eval(), cfg, cfg.run_dir, {"note": "untrained, for timing"})


def bench(ckpt: Path, video: Path, work: Path, backend: str, batch: int, threads: int, repeats: int) -> float:
    """Best frames/s of ``segment_video``; ``torch``: the torch backend (PyTorch eager on ``seg.load_model``),
    ``torch-fused``: the same with the SegFormer decode head fused as in the ONNX export, ``onnx``: onnxruntime."""
    from pipelines.infer import make_backend
    from pipelines.segment_video import segment_video
    from seg.models import fuse_for_inference

    eng = make_backend(ckpt, "torch" if backend.startswith("torch") else backend, "auto", threads)
    if backend == "torch-fused":
        eng.model = fuse_for_inference(eng.model)
    eng.predict(__import__("numpy").zeros((batch, 512, 512, 3), "uint8"))  # export / warm-up, untimed
    best = 0.0
    for _ in range(repeats):
        out = work / f"labels_{backend}"
        shutil.rmtree(out, ignore_errors=True)
        r = segment_video(ckpt, video, out, size=(512, 512), batch=batch, progress=False, engine=eng)
        best = max(best, r.fps)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2, help="runs per backend; the best frames/s is kept")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "pipeline_segment_video.md")
    a = ap.parse_args()
    import torch

    torch.set_num_threads(a.threads)
    work = Path(tempfile.mkdtemp(prefix="swapf-bench-sv-"))
    try:
        load0 = os.getloadavg()
        video = make_video(work / "flight512.mp4", a.frames)
        models = []
        if (DEMO_CKPT / "model.safetensors").is_file():
            from seg.config import load_seg_config

            scale = load_seg_config(str(DEMO_CKPT / "config.yaml")).model.input_scale
            models.append((f"demo checkpoint (SegFormer-B0, input_scale {scale:g})", DEMO_CKPT))
        models.append(("SegFormer-B0 at full resolution (input_scale 1.0)", full_res_checkpoint(work / "ck")))
        rows = []
        for name, ck in models:
            fps = {b: bench(ck, video, work, b, a.batch, a.threads, a.repeats) for b in ("torch", "torch-fused", "onnx")}
            rows.append((name, fps["torch"], fps["torch-fused"], fps["onnx"]))
            print(f"{name}: torch {fps['torch']:.2f} fps, torch with the fused head {fps['torch-fused']:.2f} fps, "
                  f"onnx {fps['onnx']:.2f} fps", flush=True)
        load1 = os.getloadavg()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    lines = ["# pipeline_segment_video: segment-video frames/s at 512 x 512, onnxruntime vs PyTorch eager", "",
             f"Command: `.venv/bin/python benchmarks/pipeline_segment_video.py --frames {a.frames} --batch {a.batch} "
             f"--threads {a.threads} --repeats {a.repeats}`", "",
             f"Machine: {describe()}, shared with other jobs (load average "
             f"{load0[0]:.2f} before, {load1[0]:.2f} after); torch {torch.__version__}, {a.threads} thread(s) for both "
             f"backends; CPU. End to end per frame: decode (OpenCV), batched inference (batch {a.batch}), argmax, "
             f"label PNG written atomically. {a.frames}-frame 512 x 512 video rendered over Dubai tile 8; best of "
             f"{a.repeats} runs per backend, all in this run. Targets: onnx >= 6 frames/s and >= 1.5x PyTorch eager. "
             "PyTorch eager runs the decode head factored (`seg.models.FactoredSegformerHead`); the ONNX export fuses "
             "it further (`seg.models.fuse_for_inference`: batch norm folded, weights precomposed; the same logits, "
             "checked at export), and the middle column runs that fused model in PyTorch eager too, to show what "
             "the fusion alone gives there.", "",
             "| model | PyTorch eager (fps) | PyTorch eager, fused head (fps) | onnxruntime (fps) | onnx / torch | onnx / torch fused |",
             "|---|---|---|---|---|---|"]
    for name, t, tf, o in rows:
        lines.append(f"| {name} | {t:.2f} | {tf:.2f} | {o:.2f} | {o / t:.2f}x | {o / tf:.2f}x |")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    print(f"results -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
