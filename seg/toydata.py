"""Tiny synthetic segmentation folders (``images/`` + ``masks/``) for tests and smoke runs.

Each image is a few axis-aligned rectangles on a background; every class has its own colour (plus
noise), so a small model can learn the task in a few dozen steps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from localize.formats import write_png

#: class colours of the toy images (RGB), by class index
TOY_COLORS = np.array([[200, 60, 60], [60, 180, 60], [60, 60, 200], [220, 200, 60], [140, 140, 140],
                       [40, 200, 220], [240, 240, 240]], dtype=np.float32)


def toy_sample(rng: np.random.Generator, size: int, n_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """``(size, size, 3) uint8`` image and ``(size, size) uint8`` class-id mask."""
    mask = np.zeros((size, size), np.uint8)
    for _ in range(6):
        c = int(rng.integers(1, n_classes))
        y, x = rng.integers(0, size - 4, 2)
        h, w = rng.integers(size // 6, size // 2, 2)
        mask[y:y + h, x:x + w] = c
    img = TOY_COLORS[mask % len(TOY_COLORS)] + rng.normal(0, 12, (size, size, 3))
    return np.clip(img, 0, 255).astype(np.uint8), mask


def write_toy_dataset(out_dir: str | Path, n: int, size: int = 32, n_classes: int = 3, seed: int = 0,
                      rgb_palette: Sequence[str] | None = None) -> Path:
    """Write ``n`` toy pairs to ``out_dir/images/%03d.png`` and ``out_dir/masks/%03d.png``.

    With ``rgb_palette`` ("#RRGGBB" per class) the masks are written as RGB colour masks.
    """
    out = Path(out_dir)
    rng = np.random.default_rng(seed)
    for i in range(n):
        img, mask = toy_sample(rng, size, n_classes)
        write_png(out / "images" / f"{i:03d}.png", img)
        if rgb_palette is not None:
            pal = np.array([[int(c[1:3], 16), int(c[3:5], 16), int(c[5:7], 16)] for c in rgb_palette], np.uint8)
            write_png(out / "masks" / f"{i:03d}.png", pal[mask])
        else:
            write_png(out / "masks" / f"{i:03d}.png", mask)
    return out
