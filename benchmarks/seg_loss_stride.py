"""Benchmark: one training step (forward, loss, backward, AdamW) with the loss at full resolution against
``loss.stride`` s (the loss on an s x s grid, each cell labelled by its majority), measured in the same run on
the same batch and threads. The strided step is also timed with the cells' majority counted as the code did
before (a one-hot per pixel, pooled: :func:`onehot_majority`, the same labels), so the record shows what the
``bincount`` in ``seg.lightning_module.cell_majority`` buys.

Rows: the demo SegFormer-B0 (64 px net input for 256 px frames, the config of ``make demo``) and
SegFormer-B0 / the VGG16 U-Net at 256 px full resolution. Writes benchmarks/results/seg_loss_stride.md::

    python benchmarks/seg_loss_stride.py --threads 1
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

import torch  # noqa: E402

from localize.formats import atomic_write_text  # noqa: E402
import seg.lightning_module as slm  # noqa: E402
from seg.config import load_seg_config  # noqa: E402
from seg.lightning_module import SegLightning  # noqa: E402
from seg.models import build_model  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from seg_throughput import timed  # noqa: E402

ROWS = [  # label, config, batch, stride
    ("demo SegFormer-B0 (input_scale 0.25, 256 px frames)", "configs/seg/segformer_b0_dubai-uav7-256_demo.yaml", 8, 4),
    ("SegFormer-B0 at 256 px (input_scale 1)", "configs/seg/segformer_b0_uav7-512.yaml", 8, 4),
    ("U-Net VGG16 at 256 px", "configs/seg/unet_vgg16_sat4-512.yaml", 4, 4),
]


def onehot_majority(masks: torch.Tensor, s: int, num_classes: int) -> torch.Tensor:
    """The cells' majority as ``cell_majority`` counted it before (the baseline): a one-hot per pixel, pooled."""
    import torch.nn.functional as F

    m = masks.long()
    m = torch.where((m >= 0) & (m < num_classes), m, torch.full_like(m, num_classes))
    counts = F.avg_pool2d(F.one_hot(m, num_classes + 1).permute(0, 3, 1, 2).float(), s)[:, :num_classes]
    best = counts.argmax(1)
    return torch.where(counts.sum(1) > 0, best, torch.full_like(best, slm.IGNORE))


def step_seconds(config: str, batch: int, stride: int, steps: int, majority=None) -> float:
    """Median seconds of a training step; ``majority``: the cells' labelling to use (default the shipped one)."""
    cfg = load_seg_config(ROOT / config, ["trainer.precision=32-true", f"loss.stride={stride}"])
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.classes)
    module = SegLightning(model, cfg, 1)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(batch, 3, 256, 256, generator=g) * 255
    y = torch.randint(0, len(cfg.classes), (batch, 256, 256), generator=g)
    model.train()

    def step():
        loss = module.train_loss(x, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    shipped = slm.cell_majority
    slm.cell_majority = majority or shipped
    try:
        return timed(step, steps, warmup=2)
    finally:
        slm.cell_majority = shipped


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--steps", type=int, default=8, help="timed steps per cell (median; default 8)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/seg_loss_stride.md"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    rows = []
    for label, config, batch, stride in ROWS:
        full = step_seconds(config, batch, 1, args.steps)
        strided = step_seconds(config, batch, stride, args.steps)
        onehot = step_seconds(config, batch, stride, args.steps, onehot_majority)
        rows.append(f"| {label} | {batch} | {full * 1e3:.0f} | {stride} | {strided * 1e3:.0f} | {full / strided:.2f}x "
                    f"| {onehot * 1e3:.0f} | {onehot / strided:.2f}x |")
        print(rows[-1], flush=True)
    lines = [
        "# seg_loss_stride: training step with the loss at full resolution vs on an s x s grid (cell majority)",
        "",
        f"Command: `.venv/bin/python {' '.join(shlex.quote(a) for a in ['benchmarks/seg_loss_stride.py'] + sys.argv[1:])}`",
        "",
        f"Machine: {describe()} (load average {load0:.2f} before, "
        f"{os.getloadavg()[0]:.2f} after); torch {torch.__version__}, {args.threads} thread(s), fp32, CPU. One step = "
        "forward, cross-entropy (+ Dice where the config has it), backward, AdamW; 256 x 256 inputs; median of "
        f"{args.steps} steps after 2 warm-up steps; both columns in this run on the same batch.",
        "",
        "| model | batch | full-resolution loss (ms/step) | loss.stride s | strided loss (ms/step) | speed-up "
        "| strided, one-hot majority (ms/step, before) | bincount / one-hot |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
