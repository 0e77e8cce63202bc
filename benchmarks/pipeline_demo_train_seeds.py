"""Benchmark: how much the demo's result depends on the UAV segmenter's training run.

Command (results in benchmarks/results/pipeline_demo_train_seeds.md)::

    .venv/bin/python benchmarks/pipeline_demo_train_seeds.py [--train-seeds 0 1 2 3] [--seeds 6]
        [--set KEY=VALUE ... --out OTHER.md]    # a recipe variant of the UAV segmenter config

The demo's SegFormer-B0 trains for about five CPU minutes from scratch, so its weights, and with them
the demo flight's labels, depend on the training seed (initialization, batch order, augmentation
draws). For each training seed the demo's UAV segmenter config is trained with that seed (its own
seed, 0, is the demo's checkpoint, trained first when missing; the others go to ``runs/demo/train_seeds/``,
and a finished one with the same settings is reused), the demo pipeline runs with it (its
``segment.checkpoint`` replaced; the same U-Net map, flight and localizer settings), and the localizer
is rerun with seeds 0..``--seeds``-1 on its labels. About 6 minutes per new training seed here.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402
from pipeline_demo import localizer_seeds  # noqa: E402

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

SCRATCH = ROOT / "runs" / "demo" / "train_seeds"


def segmenter(seed: int, overrides: list[str] = ()) -> Path:
    """The demo's UAV segmenter trained with ``seed`` (the config's own seed, without ``overrides``: the
    demo's checkpoint); ``overrides`` (``key.path=value``) change its recipe (a run folder of their own)."""
    import hashlib

    from pipelines.demo import SEG_CONFIG, ensure_checkpoint
    from seg import load_seg_config, train
    from seg.training import config_changes

    demo = load_seg_config(str(SEG_CONFIG))
    if seed == demo.seed and not overrides:
        return ensure_checkpoint(progress=False)[0]
    tag = f"_{hashlib.sha1(' '.join(overrides).encode()).hexdigest()[:8]}" if overrides else ""
    cfg = load_seg_config(str(SEG_CONFIG), [*overrides, f"seed={seed}", f"out_dir={SCRATCH / 'checkpoints'}",
                                            f"run={demo.run}{tag}_seed{seed}"])
    done = (cfg.run_dir / "model.safetensors").is_file() and (cfg.run_dir / "config.yaml").is_file() \
        and not config_changes(cfg, cfg.run_dir / "config.yaml")
    if not done:
        if cfg.run_dir.exists():  # unfinished or under other settings: this script owns the folder
            import shutil

            shutil.rmtree(cfg.run_dir)
        print(f"[train-seeds] training {cfg.run} -> {cfg.run_dir}", flush=True)
        train(cfg, progress=False)
    return cfg.run_dir


def median_frame(conv: list) -> str:
    """Median convergence frame, a run that never converged counting as later than any."""
    med = statistics.median([float("inf") if c is None else c for c in conv])
    return "never" if med == float("inf") else f"{med:g}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2, 3], help="training seeds (default 0 1 2 3)")
    ap.add_argument("--seeds", type=int, default=6, help="localizer seeds 0..N-1 per training seed (default 6)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="UAV segmenter config override for every training seed, e.g. --set stages.0.lr=0.002 "
                         "(a recipe variant; with --out elsewhere the results file keeps the shipped recipe's)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "pipeline_demo_train_seeds.md")
    a = ap.parse_args()
    os.chdir(ROOT)
    from pipelines.config import load_pipeline_config
    from pipelines.demo import PIPE_CONFIG, ensure_flight, ensure_map_checkpoint
    from pipelines.run import run_pipeline

    t0 = time.perf_counter()
    ensure_map_checkpoint(progress=False)
    base = load_pipeline_config(str(PIPE_CONFIG))
    ensure_flight(Path(base.inputs.video).parent, progress=False)
    f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
    recipe = f" with {', '.join(a.set)}" if a.set else " (seed 0 is the demo's own checkpoint)"
    lines = ["# pipeline_demo_train_seeds: the demo's result against the UAV segmenter's training seed", "",
             f"Command: `.venv/bin/python benchmarks/pipeline_demo_train_seeds.py --train-seeds "
             f"{' '.join(map(str, a.train_seeds))}{f' --seeds {a.seeds}' if a.seeds != 6 else ''}"
             f"{''.join(f' --set {o}' for o in a.set)}`", "",
             f"{describe()}. Each row: `configs/seg/segformer_b0_dubai-uav7-256_demo.yaml`{recipe} trained with that "
             "seed, the demo flight segmented with it, and the localizer run with "
             f"seeds 0-{a.seeds - 1} on those labels and the demo's U-Net map. Labels are scored against the flight's "
             "true label frames; 'Recall@10m' is the range over the localizer runs that converge (after their first "
             "convergence; a run that never converges shows '-' in the frames column), 'all' the range over the runs "
             "of each run's Recall@10m over all its frames; 'wrong' counts localizer runs with a converged frame more than 50 m off; "
             "'frames converged': the range over the runs of the share of frames claimed converged; '> 50 m': of the "
             "converged frames of all runs (pooled), those more than 50 m off. 'training (s)': from the "
             "checkpoint's metrics.json, also when this run reused the checkpoint.", "",
             "| training seed | training (s) | val mIoU / pixel acc | flight labels: pixel acc / mIoU / roof IoU | "
             "converged at frame (localizer seeds) | median | Recall@10m (runs that converge) | Recall@10m all | wrong | "
             "frames converged | > 50 m |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in a.train_seeds:
        ckpt = segmenter(s, a.set)
        out = SCRATCH / f"run_seed{s}"
        cfg = load_pipeline_config(str(PIPE_CONFIG), [f"segment.checkpoint={ckpt}", f"out_dir={out}",
                                                      "reference_true_labels=false", "segment.overlay=false"])
        result = run_pipeline(cfg, force=True, progress=False, log=lambda *_: None)
        seg = result.get("segmentation") or {}
        tm = json.loads((ckpt / "metrics.json").read_text())
        val = tm.get("val") or {}
        ms = localizer_seeds(out, out / "map" / "map.png", cfg, a.seeds, SCRATCH / f"seeds{s}")
        conv = [m.get("convergence_frame") for m in ms]
        rec = [m.get("recall10") for m in ms if m.get("recall10") is not None]
        rall = [m.get("recall10_all") or 0.0 for m in ms]
        wrong = sum((m.get("converged_wrong_fraction") or 0) > 0 for m in ms)
        cf = [m.get("converged_fraction") or 0.0 for m in ms]  # every run has the flight's frames
        off = sum(c * (m.get("converged_wrong_fraction") or 0.0) for c, m in zip(cf, ms)) / sum(cf) if sum(cf) else None
        roof = (seg.get("iou") or {}).get("roof")
        lines.append(
            f"| {s} | {f(tm.get('train_seconds'), '.0f')} | {f(val.get('mIoU'), '.3f')} / {f(val.get('pixel_accuracy'), '.1%')} | "
            f"{f(seg.get('pixel_accuracy'), '.1%')} / {f(seg.get('mIoU'), '.3f')} / {f(roof, '.2f')} | "
            f"{', '.join(f(c, 'd') for c in conv)} | "
            f"{median_frame(conv)} | "
            f"{f(min(rec) if rec else None, '.1%')}-{f(max(rec) if rec else None, '.1%')} | "
            f"{min(rall):.1%}-{max(rall):.1%} | {wrong} of {len(ms)} | {min(cf):.1%}-{max(cf):.1%} | {f(off, '.1%')} |")
        print(lines[-1], flush=True)
    lines += ["", f"Whole benchmark: {(time.perf_counter() - t0) / 60:.1f} min."]
    from localize.formats import atomic_write_text

    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
