"""Benchmark: SegFormer-B0 (from scratch) trained on synthetic UAV frames from some cities, evaluated on
frames of a held-out city (a city seed that none of the training frames come from). Target: mIoU >= 0.80.

Writes benchmarks/results/seg_segformer_synth.md (command at the top)::

    nohup nice -n 10 python benchmarks/seg_segformer_synth.py > benchmarks/results/seg_segformer_synth.log 2>&1 &

Extra arguments are config overrides (key.path=value).
"""

from __future__ import annotations

import argparse
import csv
import os
import shlex
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

from localize.formats import atomic_write_text  # noqa: E402
from seg.config import load_seg_config  # noqa: E402
from seg.metrics import format_table  # noqa: E402
from seg.training import train  # noqa: E402

TARGET_MIOU = 0.80


def city_seeds(folder: Path) -> set[int]:
    with open(folder / "index.csv", newline="") as fh:
        return {int(r["city_seed"]) for r in csv.DictReader(fh)}


def check_reused(folder: Path, frames: int, size: tuple[int, int]) -> None:
    """Frames written by an earlier run are reused only when they are what this run asks for."""
    from PIL import Image

    with open(folder / "index.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    with Image.open(folder / "images" / rows[0]["file"]) as im:
        got = im.size
    if len(rows) != frames or got != size:
        raise SystemExit(f"{folder}: holds {len(rows)} frames of {got[0]} x {got[1]} px from an earlier run, this run "
                         f"asks for {frames} of {size[0]} x {size[1]}: delete the folder or pass another --data")


def main() -> int:
    from pipelines.synth.datasets import write_uav_dataset

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/seg/segformer_b0_uav7-256_cpu-demo.yaml")
    p.add_argument("--data", default="out/synth-uav-bench", help="where the frames are written (out/ is git-ignored)")
    p.add_argument("--train-frames", type=int, default=400)
    p.add_argument("--frames-per-city", type=int, default=50)
    p.add_argument("--val-frames", type=int, default=48)
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--out", default="benchmarks/results/seg_segformer_synth.md")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--fresh", action="store_true", help="delete the run folder's earlier checkpoints first")
    p.add_argument("overrides", nargs="*")
    a = p.parse_args()
    os.chdir(ROOT)
    data = Path(a.data)
    size = (a.size, a.size)
    t0 = time.time()
    if not (data / "train" / "index.csv").is_file():
        write_uav_dataset(data / "train", a.train_frames, seed=101, size=size, frames_per_city=a.frames_per_city)
    if not (data / "val" / "index.csv").is_file():
        write_uav_dataset(data / "val", a.val_frames, seed=202, size=size, frames_per_city=a.val_frames)
    for split, n in (("train", a.train_frames), ("val", a.val_frames)):
        check_reused(data / split, n, size)
    train_cities, val_cities = city_seeds(data / "train"), city_seeds(data / "val")
    if train_cities & val_cities:
        raise SystemExit(f"held-out city also in training data: {sorted(train_cities & val_cities)}")
    gen_s = time.time() - t0
    overrides = [f"data.root={data}", "data.train=[train]", "data.val=[val]", f"data.crop_size={a.size}",
                 "run=segformer_b0_synth-uav7", "trainer.select=last", "trainer.progress_bar=false"] + a.overrides
    cfg = load_seg_config(a.config, overrides)
    if a.fresh and not a.resume:
        shutil.rmtree(cfg.run_dir, ignore_errors=True)
    m = train(cfg, resume=a.resume, progress=False)
    val = m["val"]
    command = f".venv/bin/python benchmarks/{Path(__file__).name} " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    lines = [
        "# seg_segformer_synth: SegFormer-B0 from scratch on synthetic UAV frames, held-out city",
        "",
        f"Command: `{command}`",
        "",
        f"Data: {a.train_frames} training frames from {len(train_cities)} synthetic cities, {a.val_frames} "
        f"evaluation frames from {len(val_cities)} held-out {'city' if len(val_cities) == 1 else 'cities'}, {a.size} x {a.size} px (generated in {gen_s:.0f} s).",
        f"Config: `{a.config}` {' '.join(overrides)}; torch threads {cfg.trainer.num_threads}; max_time {cfg.trainer.max_time}.",
        f"Machine: {describe()}; precision {m.get('precision', '?')}.",
        f"Trained {m['epochs']} epochs / {m['steps']} steps in {m['train_seconds'] / 60:.1f} min; weights kept: {m['selected']}.",
        "",
        format_table(val),
        "",
        f"Target mIoU >= {TARGET_MIOU:.2f}: {'PASS' if val['mIoU'] >= TARGET_MIOU else 'FAIL'} ({val['mIoU']:.3f}).",
        f"Confusion matrix: `{cfg.run_dir}/confusion.csv`.",
    ]
    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
