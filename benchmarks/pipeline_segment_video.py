"""Benchmark: ``swapf segment-video`` frames/s at 512 x 512, onnxruntime vs PyTorch eager, same run.

Command (results in benchmarks/results/pipeline_segment_video.md)::

    .venv/bin/python benchmarks/pipeline_segment_video.py [--frames 48] [--batch 4] [--threads 2] [--repeats 5]

A 512 x 512 video is rendered over Dubai tile 8 (the demo's renderer), then segmented end to end
(decode, resize, batched inference, argmax, PNG writing) by ``segment_video`` with three engines on the
same frames, in the same process: PyTorch eager on the model as trained (``seg.load_model``), the
torch backend (PyTorch eager on the model as ``seg.models.fuse_for_inference`` prepares it: what
``--backend torch`` runs) and the onnx backend. Each round (``--repeats`` of them) runs every engine
once, one after the other, so a slow spell of this shared VM hits all of them; the best frames/s of
each engine is kept, and the ratios are also computed within each round (their median is less
sensitive to a slow spell that hits one run). A ratio target counts as met only when both reach it. Models: the demo
checkpoint as trained (SegFormer-B0 at its trained ``input_scale``, 0.25: the net runs at 128 px) when
it exists, and SegFormer-B0 at full resolution (``input_scale`` 1.0, seeded untrained weights: the
speed does not depend on the values). The ONNX export is done before timing (it is cached in the
checkpoint folder). The machine's load average is printed: the 2 cores are shared.
"""

from __future__ import annotations

import argparse
import os
import statistics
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


def bench(ckpt: Path, video: Path, work: Path, batch: int, threads: int, repeats: int) -> dict[str, list[float]]:
    """End-to-end frames/s of ``segment_video`` per engine and round: each round runs every engine once,
    one after the other (the order rotating, so that no engine always runs first or last), so a slow
    spell of the shared VM hits the engines of a round alike."""
    from pipelines.segment_video import segment_video

    engines = {k: engine(ckpt, k, batch, threads) for k in ENGINES}
    fps: dict[str, list[float]] = {k: [] for k in ENGINES}
    for i in range(repeats):
        for k in ENGINES[i % len(ENGINES):] + ENGINES[:i % len(ENGINES)]:  # the order rotates from round to round
            eng = engines[k]
            out = work / f"labels_{k}"
            shutil.rmtree(out, ignore_errors=True)
            r = segment_video(ckpt, video, out, size=(512, 512), batch=batch, progress=False, engine=eng)
            fps[k].append(r.fps)
    return fps


def paired(fps: dict[str, list[float]], num: str, den: str) -> tuple[float, float, float]:
    """(median, min, max) over the rounds of the ratio ``num`` / ``den`` within a round."""
    r = [a / b for a, b in zip(fps[num], fps[den])]
    return statistics.median(r), min(r), max(r)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5,
                    help="rounds; each runs every engine once (the best frames/s per engine, and the ratios per round)")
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
            runs = bench(ck, video, work, a.batch, a.threads, a.repeats)
            rows.append((name, {k: max(v) for k, v in runs.items()}, runs))
            print(f"{name}: " + ", ".join(f"{k} {max(v):.2f} fps (runs {', '.join(f'{x:.2f}' for x in v)})"
                                           for k, v in runs.items()), flush=True)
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
             "runs per engine (rounds, each running every engine once), all in this run. Targets: onnx >= 6 frames/s and "
             ">= 1.5x PyTorch eager. Engines: PyTorch eager on the model as trained (`seg.load_model`: the decode head "
             "factored, `seg.models.FactoredSegformerHead`); the torch backend, PyTorch eager on the model prepared "
             "for inference (`seg.models.fuse_for_inference`: the decode head fused, the activations channels-last; "
             "the same logits), what `--backend torch` runs; the onnx backend (that prepared model exported, run by "
             "onnxruntime). Both backends split a batch into runs of at most `pipelines.infer.CPU_RUN_PIXELS` network "
             "pixels on CPU; the model as trained runs each batch whole.", "",
             "| model | PyTorch eager, as trained (fps) | torch backend (fps) | onnx backend (fps) | onnx / torch backend "
             "| onnx / as trained |",
             "|---|---|---|---|---|---|"]
    for name, f, _ in rows:
        t0, t, o = f["torch-as-trained"], f["torch"], f["onnx"]
        lines.append(f"| {name} | {t0:.2f} | {t:.2f} | {o:.2f} | {o / t:.2f}x | {o / t0:.2f}x |")
    lines += ["", f"The same ratios paired by round (each round runs the three engines one after the other; median "
              f"over the {a.repeats} rounds, range in brackets): less sensitive than the best runs to a slow spell "
              "that hits one engine's run only.", "",
              "| model | onnx / torch backend, per round | onnx / as trained, per round |", "|---|---|---|"]
    for name, _, runs in rows:
        cells = [paired(runs, "onnx", den) for den in ("torch", "torch-as-trained")]
        lines.append(f"| {name} | " + " | ".join(f"{m:.2f}x ({lo:.2f}-{hi:.2f}x)" for m, lo, hi in cells) + " |")
    # the targets, judged at full resolution (the 512 x 512 frames); the ratio against each of
    # the two eager baselines, the torch backend first (what a user compares --backend onnx with), on the
    # best runs and paired by round
    f, runs = rows[-1][1], rows[-1][2]
    o, t, t0 = f["onnx"], f["torch"], f["torch-as-trained"]
    pt, pt0 = paired(runs, "onnx", "torch")[0], paired(runs, "onnx", "torch-as-trained")[0]
    ok = lambda b: "met" if b else "**missed**"  # noqa: E731
    lines += ["", "| target (full resolution) | best runs | paired by round (median) | |", "|---|---|---|---|",
              f"| onnx >= 6 frames/s | {o:.2f} | {statistics.median(runs['onnx']):.2f} | "
              f"{ok(o >= 6 and statistics.median(runs['onnx']) >= 6)} |",
              f"| onnx >= 1.5x PyTorch eager: the torch backend | {o / t:.2f}x | {pt:.2f}x | "
              f"{ok(o / t >= 1.5 and pt >= 1.5)} |",
              f"| onnx >= 1.5x PyTorch eager: the model as trained | {o / t0:.2f}x | {pt0:.2f}x | "
              f"{ok(o / t0 >= 1.5 and pt0 >= 1.5)} |"]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    from localize.formats import atomic_write_text

    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print(f"results -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
