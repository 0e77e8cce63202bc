"""Benchmark: ``swapf segment-video`` frames/s at 512 x 512, onnxruntime vs PyTorch eager, same run.

Command (results in benchmarks/results/pipeline_segment_video.md)::

    .venv/bin/python benchmarks/pipeline_segment_video.py [--frames 48] [--batch 4] [--threads 2] [--repeats 3]

A 512 x 512 video is rendered over Dubai tile 8 (the demo's renderer), then segmented end to end
(decode, resize, batched inference, argmax, PNG writing) by ``segment_video`` with three engines on the
same frames, in the same process: PyTorch eager on the model as trained (``seg.load_model``), the
torch backend (PyTorch eager on the model as ``seg.models.fuse_for_inference`` prepares it: what
``--backend torch`` runs) and the onnx backend. The repeats alternate between the engines, so a slow
spell of this shared VM hits all of them, and the best frames/s of each is kept. Models: the demo
checkpoint as trained (SegFormer-B0 at its trained ``input_scale``, 0.25: the net runs at 128 px) when
it exists, and SegFormer-B0 at full resolution (``input_scale`` 1.0, seeded untrained weights: the
speed does not depend on the values). The ONNX export is done before timing (it is cached in the
checkpoint folder). The machine's load average is printed: the 2 cores are shared.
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
SEG_CONFIG = ROOT / "configs" / "seg" / "segformer_b0_dubai-uav7-256_demo.yaml"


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


ENGINES = ("torch-as-trained", "torch", "onnx")


class AsTrained:
    """PyTorch eager on the model as trained: ``seg.load_model(ckpt).predict`` on each whole batch."""

    name, device = "torch", "cpu"

    def __init__(self, ckpt: Path):
        from seg import load_model

        self.model = load_model(ckpt, "cpu")
        self.classes = self.model.classes
        self.predict = self.model.predict


def engine(ckpt: Path, kind: str, batch: int, threads: int):
    """A warmed-up engine: ``torch-as-trained`` (:class:`AsTrained`), ``torch`` (the torch backend) or
    ``onnx`` (the onnx backend; its export happens here, untimed)."""
    import numpy as np

    from pipelines.infer import make_backend

    eng = AsTrained(ckpt) if kind == "torch-as-trained" else make_backend(ckpt, kind, "cpu", threads)
    eng.predict(np.zeros((batch, 512, 512, 3), "uint8"))
    return eng


def bench(ckpt: Path, video: Path, work: Path, batch: int, threads: int, repeats: int) -> dict[str, float]:
    """Best end-to-end frames/s of ``segment_video`` per engine, the repeats alternating between engines."""
    from pipelines.segment_video import segment_video

    engines = {k: engine(ckpt, k, batch, threads) for k in ENGINES}
    best = dict.fromkeys(ENGINES, 0.0)
    for _ in range(repeats):
        for k, eng in engines.items():
            out = work / f"labels_{k}"
            shutil.rmtree(out, ignore_errors=True)
            r = segment_video(ckpt, video, out, size=(512, 512), batch=batch, progress=False, engine=eng)
            best[k] = max(best[k], r.fps)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="runs per engine, alternating; the best frames/s is kept")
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
            fps = bench(ck, video, work, a.batch, a.threads, a.repeats)
            rows.append((name, fps))
            print(f"{name}: " + ", ".join(f"{k} {v:.2f} fps" for k, v in fps.items()), flush=True)
        load1 = os.getloadavg()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    lines = ["# pipeline_segment_video: segment-video frames/s at 512 x 512, onnxruntime vs PyTorch eager", "",
             f"Command: `.venv/bin/python benchmarks/pipeline_segment_video.py --frames {a.frames} --batch {a.batch} "
             f"--threads {a.threads} --repeats {a.repeats}`", "",
             f"Machine: {describe()}, shared with other jobs (load average "
             f"{load0[0]:.2f} before, {load1[0]:.2f} after); torch {torch.__version__}, {a.threads} thread(s) for every "
             f"engine; CPU. End to end per frame: decode (OpenCV), batched inference (batch {a.batch}), argmax, label "
             f"PNG written atomically. {a.frames}-frame 512 x 512 video rendered over Dubai tile 8; best of {a.repeats} "
             "runs per engine, the runs alternating between engines, all in this run. Targets: onnx >= 6 frames/s and "
             ">= 1.5x PyTorch eager. Engines: PyTorch eager on the model as trained (`seg.load_model`: the decode head "
             "factored, `seg.models.FactoredSegformerHead`); the torch backend, PyTorch eager on the model prepared "
             "for inference (`seg.models.fuse_for_inference`: the decode head fused, the activations channels-last; "
             "the same logits), what `--backend torch` runs; the onnx backend (that prepared model exported, run by "
             "onnxruntime). Both backends split a batch into runs of at most `pipelines.infer.CPU_RUN_PIXELS` network "
             "pixels on CPU; the model as trained runs each batch whole.", "",
             "| model | PyTorch eager, as trained (fps) | torch backend (fps) | onnx backend (fps) | onnx / torch backend "
             "| onnx / as trained |",
             "|---|---|---|---|---|---|"]
    for name, f in rows:
        t0, t, o = f["torch-as-trained"], f["torch"], f["onnx"]
        lines.append(f"| {name} | {t0:.2f} | {t:.2f} | {o:.2f} | {o / t:.2f}x | {o / t0:.2f}x |")
    # the targets, judged at full resolution (the 512 x 512 frames); the ratio against each of
    # the two eager baselines, the torch backend first (what a user compares --backend onnx with)
    f = rows[-1][1]
    o, t, t0 = f["onnx"], f["torch"], f["torch-as-trained"]
    ok = lambda b: "met" if b else "**missed**"  # noqa: E731
    lines += ["", "| target (full resolution) | result | |", "|---|---|---|",
              f"| onnx >= 6 frames/s | {o:.2f} | {ok(o >= 6)} |",
              f"| onnx >= 1.5x PyTorch eager: the torch backend | {o / t:.2f}x | {ok(o / t >= 1.5)} |",
              f"| onnx >= 1.5x PyTorch eager: the model as trained | {o / t0:.2f}x | {ok(o / t0 >= 1.5)} |"]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    from localize.formats import atomic_write_text

    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print(f"results -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
