"""Evaluate a model on tiled images: confusion matrix -> per-class IoU, mIoU, pixel accuracy."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from localize.formats import atomic_write_text, check_writable
from seg.metrics import confusion_metric, summarize, write_confusion
from seg.models import SegModel


def confusion_on(model: SegModel, dataset, batch_size: int = 4, progress: bool = True, desc: str = "evaluate") -> np.ndarray:
    """``(C, C) int64`` confusion counts (rows = truth) of ``model`` over a dataset of (image, mask) pairs."""
    device = model.device
    cm = confusion_metric(model.num_classes).to(device)
    was_training = model.training
    model.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    with torch.inference_mode():
        for images, masks in tqdm(loader, desc=desc, disable=not progress, leave=False):
            images = images.to(device)
            if device.type == "cuda":
                with torch.autocast("cuda", dtype=torch.float16):
                    logits = model(images)
            else:
                logits = model(images)
            cm.update(logits.argmax(1), masks.to(device))
    model.train(was_training)
    return cm.compute().cpu().numpy().astype(np.int64)


def evaluate(model: SegModel, dataset, out_dir: Optional[str | Path] = None, batch_size: int = 4,
             progress: bool = True, meta: Optional[dict] = None) -> dict:
    """Metrics dict (see :func:`seg.metrics.summarize`); with ``out_dir`` also writes ``metrics.json``
    (with ``meta``, e.g. the data evaluated), ``confusion.csv`` and ``confusion.png`` there."""
    if out_dir is not None:
        check_writable(Path(out_dir))  # before the (long) pass over the data
    cm = confusion_on(model, dataset, batch_size, progress)
    if int(cm.sum()) == 0:
        raise ValueError(f"no labelled pixel to score in {len(dataset)} tile(s): every mask pixel is ignored (255) "
                         "or remapped to null; expected masks with at least one pixel of the model's classes")
    metrics = summarize(cm, model.classes)
    metrics["confusion"] = cm.tolist()
    if out_dir is not None:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        write_confusion(cm, model.classes, d / "confusion.csv", d / "confusion.png")
        atomic_write_text(d / "metrics.json", json.dumps({**(meta or {}), **metrics}, indent=2) + "\n")
    return metrics
