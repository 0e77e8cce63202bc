"""Segmentation metrics from one confusion matrix (torchmetrics): per-class IoU by name, mIoU, pixel accuracy.

The confusion matrix (rows = ground truth, columns = prediction, pixel counts, 255 ignored) is saved as
CSV and PNG; the localizer reads the CSV for per-class reliability.
"""

from __future__ import annotations

import io
import os
from typing import Sequence

import numpy as np
import torch

from localize.formats import atomic_write_bytes, atomic_write_text
from localize.taxonomy import IGNORE


def confusion_metric(num_classes: int):
    """A torchmetrics ``MulticlassConfusionMatrix`` ignoring 255 (raw counts)."""
    from torchmetrics.classification import MulticlassConfusionMatrix

    return MulticlassConfusionMatrix(num_classes=num_classes, ignore_index=IGNORE, validate_args=False)


def summarize(confusion: np.ndarray | torch.Tensor, classes: Sequence[str]) -> dict:
    """``(C, C)`` counts (rows = truth) -> ``{"mIoU", "pixel_accuracy", "iou": {name: IoU}, "pixels"}``.

    A class absent from both truth and prediction has IoU ``None`` and is left out of the mean.
    """
    cm = np.asarray(confusion.cpu() if isinstance(confusion, torch.Tensor) else confusion, dtype=np.float64)
    tp = np.diag(cm)
    union = cm.sum(0) + cm.sum(1) - tp
    total = cm.sum()
    iou = {}
    for name, t, u in zip(classes, tp, union):
        iou[name] = float(t / u) if u > 0 else None
    valid = [v for v in iou.values() if v is not None]
    return {
        "mIoU": float(np.mean(valid)) if valid else 0.0,
        "pixel_accuracy": float(tp.sum() / total) if total > 0 else 0.0,
        "iou": iou,
        "pixels": int(total),
    }


def write_confusion(confusion: np.ndarray | torch.Tensor, classes: Sequence[str], csv_path: str | os.PathLike,
                    png_path: str | os.PathLike | None = None) -> None:
    """Write the confusion matrix as CSV (``truth\\pred`` header, integer counts) and a row-normalized PNG."""
    import csv
    import io

    cm = np.asarray(confusion.cpu() if isinstance(confusion, torch.Tensor) else confusion).astype(np.int64)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")  # quoted where a class name holds a comma or a quote
    w.writerow(["truth\\pred", *classes])
    for name, row in zip(classes, cm):
        w.writerow([name, *(int(v) for v in row)])
    atomic_write_text(csv_path, buf.getvalue())
    if png_path is None:
        return
    from matplotlib.figure import Figure  # not pyplot: a notebook's backend and figures are left alone

    norm = cm / np.maximum(cm.sum(1, keepdims=True), 1)
    n = len(classes)
    fig = Figure(figsize=(1.0 + 0.8 * n, 0.8 + 0.7 * n), dpi=100)
    ax = fig.subplots()
    ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
    ax.set_xticks(range(n), classes, rotation=45, ha="right")
    ax.set_yticks(range(n), classes)
    ax.set_xlabel("prediction")
    ax.set_ylabel("truth")
    for i in range(n):
        for j in range(n):
            ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=8, color="white" if norm[i, j] > 0.5 else "black")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(png_path, buf.getvalue())


def format_table(metrics: dict) -> str:
    """Markdown table of per-class IoU plus mIoU and pixel accuracy."""
    rows = ["| class | IoU |", "| --- | --- |"]
    for name, v in metrics["iou"].items():
        rows.append(f"| {name} | {'n/a' if v is None else f'{v:.3f}'} |")
    rows.append(f"| **mIoU** | **{metrics['mIoU']:.3f}** |")
    rows.append(f"| pixel accuracy | {metrics['pixel_accuracy'] * 100:.1f} % |")
    return "\n".join(rows)
