"""Export a checkpoint to ONNX and check its outputs against PyTorch with onnxruntime.

Writes CHECKPOINT/model-<W>x<H>.onnx (or --out) once onnxruntime's outputs match PyTorch's.

Example (after the README's `swapf train --config configs/seg/segformer_b0_uav7-512.yaml`):

    swapf export-onnx --checkpoint checkpoints/segformer_b0_uav7-512 --size 512x512
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from localize.argtypes import out_path


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 512x512") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"--size {text!r}: expected positive sizes")
    return w, h


#: opsets both models export and check at (measured: SegFormer's scaled-dot-product attention needs 14)
OPSETS = (14, 23)


def _opset(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--opset {text!r}: expected an integer") from None
    if not OPSETS[0] <= v <= OPSETS[1]:
        raise argparse.ArgumentTypeError(f"--opset {v}: expected {OPSETS[0]}-{OPSETS[1]}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="checkpoint folder (holds model.safetensors, config.yaml), or its model.safetensors")
    parser.add_argument("--out", default=None, type=out_path, help="ONNX file (default: CHECKPOINT/model-WxH.onnx)")
    parser.add_argument("--size", type=_size, default=None, help="input WIDTHxHEIGHT (default: data.crop_size square)")
    parser.add_argument("--opset", type=_opset, default=17,
                        help=f"ONNX opset, {OPSETS[0]}-{OPSETS[1]} (default 17; SegFormer's attention needs >= 14)")


def main(args: argparse.Namespace) -> int:
    from localize.formats import FormatError, check_writable
    from localize.schema import load_config
    from seg.checkpoint import checkpoint_dir, load_model
    from seg.config import SegConfig
    from seg.export import check_onnx, export_onnx

    ckpt = checkpoint_dir(args.checkpoint)
    model = load_model(ckpt, device="cpu")
    if args.size is None:
        c = load_config(SegConfig, ckpt / "config.yaml").data.crop_size
        w, h = c, c
    else:
        w, h = args.size
    out = Path(args.out) if args.out else ckpt / f"model-{w}x{h}.onnx"
    if out.is_dir():
        raise FormatError(f"{out}: --out is a folder, expected the path of the .onnx file to write")
    if out.suffix.lower() != ".onnx":
        raise FormatError(f"{out}: --out must end in .onnx")
    check_writable(out.parent, "--out's folder")
    # exported beside the target and renamed only once onnxruntime agrees with PyTorch: a graph that
    # fails the check never sits at the path other tools read. The check's batch (3) differs from the
    # export trace's (2), so a batch size frozen into the graph would fail it.
    unchecked = out.with_name(f".{out.name}.unchecked")
    try:
        export_onnx(model, unchecked, h, w, opset=args.opset)
        check = check_onnx(model, unchecked, h, w, batch=3)
        os.replace(unchecked, out)
    finally:
        if unchecked.exists():
            unchecked.unlink()
    print(f"wrote {out} ({w}x{h}, classes {list(model.classes)}); onnxruntime vs PyTorch: "
          f"max |logit diff| {check['max_abs_diff']:.2e}, label agreement {check['label_agreement'] * 100:.2f} %")
    return 0
