"""Train a segmentation model from a YAML config.

Examples::

    swapf train --config configs/seg/unet_vgg16_dubai-sat4.yaml
    swapf train --config configs/seg/segformer_b0_uav7-512.yaml stages.0.epochs=5 trainer.num_threads=2
    swapf train --config configs/seg/unet_vgg16_dubai-sat4.yaml --resume
    swapf train --config configs/seg/unet_vgg16_dubai-sat4.yaml run=my_run    # a new run folder

Outputs go to <out_dir>/<run>/ (out_dir defaults to checkpoints/): model.safetensors (the weights),
config.yaml (the resolved config), classes.json, metrics.json (validation scores, steps, time),
confusion.csv and confusion.png (the validation confusion matrix), lightning/ (the last and, when
validated, the best training checkpoint, for --resume) and logs/ (CSV and TensorBoard). A folder that
holds an earlier run's checkpoints or finished weights is never overwritten: continue it with --resume
(under the settings it was started with; only where and how long it runs may change), or give another
run=NAME or out_dir=DIR.
"""

from __future__ import annotations

import argparse
import json

from localize.argtypes import positive_int


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="run config YAML (configs/seg/*.yaml)")
    parser.add_argument("overrides", nargs="*", metavar="key.path=value", help="config overrides, e.g. stages.0.epochs=2")
    parser.add_argument("--set", dest="set_overrides", action="append", default=[], metavar="key.path=value",
                        help="the same as a positional override (the spelling of swapf localize / auv-sim / evaluate); "
                             "repeatable")
    parser.add_argument("--resume", action="store_true", help="continue the run from <run>/lightning/last.ckpt")
    parser.add_argument("--resume-from", default=None, metavar="CKPT", help="continue the run from this Lightning .ckpt")
    parser.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads (same as trainer.num_threads=N)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (one line per epoch instead)")


def main(args: argparse.Namespace) -> int:
    from seg.config import load_seg_config
    from seg.metrics import format_table
    from seg.training import train

    overrides = list(args.overrides) + list(args.set_overrides)
    if args.threads is not None:
        overrides.append(f"trainer.num_threads={args.threads}")
    cfg = load_seg_config(args.config, overrides)
    resume = args.resume_from or args.resume
    metrics = train(cfg, resume=resume, progress=False if args.no_progress else None)
    print(f"run folder: {cfg.run_dir}  (weights: {metrics.get('selected')}, {metrics.get('steps')} steps, {metrics.get('train_seconds')} s)")
    if "val" in metrics:
        print(format_table(metrics["val"]))
    else:
        print(json.dumps(metrics, indent=2))
    return 0
