"""Evaluate a checkpoint on folders of images/ + masks/ (per-class IoU, mIoU, pixel accuracy, confusion matrix).

Masks are decoded with the checkpoint's data config (mask format, palette, remap) unless overridden.

Writes per-class IoU, mIoU and pixel accuracy (metrics.json), the confusion matrix (confusion.csv and
confusion.png) into --out (default CHECKPOINT/eval-<data folder names>), and prints the table.

Examples (the second after the README's `swapf synth dataset uav ... --out out/synth-uav/val` and
`swapf train --config configs/seg/segformer_b0_uav7-512.yaml`):

    swapf evaluate --checkpoint checkpoints/unet_vgg16_dubai-sat4 --data ../shared/data/dubai-mbrsc/tile8
    swapf evaluate --checkpoint checkpoints/segformer_b0_uav7-512 --data out/synth-uav/val --set data.mask_format=index
"""

from __future__ import annotations

import argparse
from pathlib import Path

from localize.argtypes import out_path


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a positive integer")
    return v


def _tile(text: str) -> int:
    v = _positive(text)
    if v < 8:  # as data.val_tile: a 2 px tile padded to 32 scores nothing meaningful
        raise argparse.ArgumentTypeError(f"got {text!r}, expected at least 8 pixels (as data.val_tile)")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="checkpoint folder (holds model.safetensors, config.yaml), or its model.safetensors")
    parser.add_argument("--data", required=True, nargs="+", help="folder(s) holding images/ and masks/")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="data.key=value",
                        help="override a key of the checkpoint's data config, e.g. data.mask_format=index (repeatable; "
                             "only data.* keys: the model comes from the checkpoint's weights)")
    parser.add_argument("--tile", type=_tile, default=None,
                        help="tile side for large images, at least 8 (default: data.val_tile)")
    parser.add_argument("--batch", type=_positive, default=4, help="tiles per inference batch")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto", help="auto: CUDA when present")
    parser.add_argument("--out", default=None, type=out_path, help="output folder (default: CHECKPOINT/eval-<data folder name>; several: their names joined by +)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from localize.schema import load_config
    from seg.checkpoint import checkpoint_dir, load_model
    from seg.config import SegConfig
    from seg.data import TileDataset, check_dataset_classes, find_pairs
    from seg.evaluation import evaluate
    from seg.metrics import format_table

    given = Path(args.checkpoint)
    ckpt = given.parent if given.name == "model.safetensors" else given  # what the message below names
    other = [o for o in args.overrides if not o.split("=", 1)[0].strip().startswith("data.")]
    if other:
        raise ValueError(f"--set {other[0]}: evaluate overrides only data.* keys (the data config); the model "
                         f"and classes come from {ckpt / 'model.safetensors'} and {ckpt / 'config.yaml'}")
    ckpt = checkpoint_dir(given)
    cfg = load_config(SegConfig, ckpt / "config.yaml", args.overrides)
    model = load_model(ckpt, device=args.device)
    pairs = []
    for folder in args.data:
        f = Path(folder)
        pairs += find_pairs(f.parent, [f.name], cfg.data.image_dir, cfg.data.mask_dir, "evaluate", option="--data")
    check_dataset_classes(cfg, [Path(f) for f in args.data], f"the checkpoint ({ckpt / 'config.yaml'})")
    ds = TileDataset(cfg, pairs, tile=args.tile)
    # one folder per dataset (or set of datasets): several --data must not overwrite the first one's results
    out = Path(args.out) if args.out else ckpt / ("eval-" + "+".join(Path(d).resolve().name for d in args.data))
    if out.resolve() == ckpt.resolve() or (out / "model.safetensors").exists():
        # training's metrics.json and confusion.csv live there (the localizer's class reliability reads it)
        raise ValueError(f"--out {out}: a checkpoint folder; its metrics.json and confusion.csv are its training's, "
                         "expected another folder for this evaluation")
    done = out / "metrics.json"
    data = [str(Path(d).resolve()) for d in args.data]
    if not args.out and done.is_file():
        import json

        try:
            before = json.loads(done.read_text(encoding="utf-8")).get("data")
        except (OSError, ValueError, AttributeError):
            before = None
        if before is not None and before != data:  # e.g. --data a/val, then --data b/val: both 'eval-val'
            raise ValueError(f"{out}: holds the evaluation of {before}, not of {data}; give --out for this one")
    metrics = evaluate(model, ds, out, batch_size=args.batch, progress=not args.no_progress,
                       meta={"checkpoint": str(ckpt.resolve()), "data": data})
    print(f"{len(pairs)} image(s), {metrics['pixels']} labelled pixels; results in {out}")
    print(format_table(metrics))
    return 0
