"""Benchmark: the VGG16 U-Net trained from scratch on Dubai tiles 1-7, evaluated on tile 8.

Targets (issue 4): at most 60 minutes on this machine, mIoU on tile 8 >= 0.60, pixel accuracy >= 85 %.
Writes benchmarks/results/seg_dubai_unet.md (command at the top). Run in the background, e.g.::

    nohup nice -n 10 .venv/bin/python benchmarks/seg_dubai_unet.py > benchmarks/results/seg_dubai_unet.log 2>&1 &

Extra arguments are config overrides (key.path=value); ``--resume`` continues an interrupted run.
"""

from __future__ import annotations

import argparse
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

from _machine import describe, shown  # noqa: E402

from localize.formats import atomic_write_text  # noqa: E402
from seg.config import load_seg_config  # noqa: E402
from seg.metrics import format_table  # noqa: E402
from seg.training import train  # noqa: E402

TARGET_MIOU, TARGET_ACC, TARGET_MIN = 0.60, 0.85, 60.0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/seg/unet_vgg16_dubai-sat4.yaml")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--fresh", action="store_true", help="delete the run folder's earlier checkpoints first")
    p.add_argument("--out", default="benchmarks/results/seg_dubai_unet.md")
    p.add_argument("overrides", nargs="*")
    a = p.parse_args()
    os.chdir(ROOT)
    command = f".venv/bin/python benchmarks/{Path(__file__).name} " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    cfg = load_seg_config(a.config, a.overrides)
    if a.fresh and not a.resume:
        shutil.rmtree(cfg.run_dir, ignore_errors=True)
    t0 = time.time()
    m = train(cfg, resume=a.resume, progress=False)
    total_min = (time.time() - t0) / 60
    val = m["val"]
    ok = lambda b: "PASS" if b else "FAIL"  # noqa: E731
    lines = [
        "# seg_dubai_unet: U-Net (VGG16-BN, from scratch) on Dubai tiles 1-7, evaluated on tile 8",
        "",
        f"Command: `{command}`" + (" (resumed)" if a.resume else ""),
        "",
        f"Config: `{a.config}` {' '.join(a.overrides)}; torch threads: {cfg.trainer.num_threads}; "
        f"max_time {cfg.trainer.max_time}; weights kept: {m['selected']} (no selection on tile 8).",
        f"Machine: {describe()}; precision {m.get('precision', '?')}.",
        f"Trained {m['epochs']} epochs / {m['steps']} of {m.get('planned_steps', '?')} planned optimizer steps in "
        f"{m['train_seconds'] / 60:.1f} min" + (f" (stopped early {m['stopped_early']})" if m.get("stopped_early") else "") + "; "
        f"whole benchmark (data loading, training, tile-8 evaluation) {total_min:.1f} min.",
        "",
        format_table(val),
        "",
        "| target | value | |",
        "| --- | --- | --- |",
        f"| mIoU >= {TARGET_MIOU:.2f} | {shown(val['mIoU'], 3, TARGET_MIOU)} | {ok(val['mIoU'] >= TARGET_MIOU)} |",
        f"| pixel accuracy >= {TARGET_ACC * 100:.0f} % | {shown(val['pixel_accuracy'], 1, TARGET_ACC, scale=100)} % | "
        f"{ok(val['pixel_accuracy'] >= TARGET_ACC)} |",
        f"| time <= {TARGET_MIN:.0f} min | {shown(total_min, 1, TARGET_MIN)} min | {ok(total_min <= TARGET_MIN)} |",
        "",
        f"Evaluated pixels: {val['pixels']} (water and unlabeled ignored). Confusion matrix: "
        f"`{cfg.run_dir}/confusion.csv` / `.png`; per-epoch log: `{cfg.run_dir}/logs/csv/metrics.csv`.",
    ]
    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
