"""Convert a Dubai MBRSC tile (RGB image + RGB palette mask) to a swapf semantic map.

Dataset: "Semantic segmentation of aerial imagery" by Humans in the Loop, imagery of Dubai from the
Mohammed Bin Rashid Space Centre (MBRSC), CC0 1.0. The mask colours (verified by eye; the
dataset's own classes.json is wrong) are in ``DUBAI_PALETTE``; any other colour is an error.
Tile 8 part 3 is vendored in ``data/dubai/`` (see its README.md) and read by :func:`load_dubai_tile8`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from localize.formats import FormatError, PathLike, SemanticMap, read_image_rgb, write_map, write_png
from localize.taxonomy import IGNORE, SAT_CLASSES, WORLD_CLASSES

#: RGB colour -> world class name (None = unlabeled -> 255)
DUBAI_PALETTE: dict[tuple[int, int, int], Optional[str]] = {
    (0x3C, 0x10, 0x98): "building",
    (0x84, 0x29, 0xF6): "ground",
    (0x6E, 0xC1, 0xE4): "road",
    (0xFE, 0xDD, 0x3A): "vegetation",
    (0xE2, 0xA9, 0x29): "water",
    (0x9B, 0x9B, 0x9B): None,
    (0x00, 0x00, 0x00): None,
}

#: the vendored tile (relative to the repository root)
DATA_DIR = Path(__file__).resolve().parents[2] / "data" / "dubai"
TILE8_IMAGE = DATA_DIR / "tile8_part3.jpg"
TILE8_MASK = DATA_DIR / "tile8_part3_mask.png"
ATTRIBUTION = ('"Semantic segmentation of aerial imagery" by Humans in the Loop, imagery from MBRSC '
               "(Mohammed Bin Rashid Space Centre), CC0 1.0")


def decode_palette_mask(mask_rgb: np.ndarray, path: PathLike = "<mask>", water: str = "keep") -> np.ndarray:
    """(H, W, 3) uint8 RGB palette mask -> (H, W) uint8 WORLD_CLASSES ids (unlabeled -> 255).

    ``water='keep'`` keeps water as the world class 'water'; ``'ignore'`` maps it to 255. A colour
    outside the palette raises FormatError naming the file, the colour, its pixel count and the
    (row, col) of its first pixel.
    """
    if water not in ("keep", "ignore"):
        raise ValueError(f"water={water!r}, expected 'keep' or 'ignore'")
    if mask_rgb.ndim != 3 or mask_rgb.shape[2] != 3:
        raise FormatError(f"{path}: mask has shape {mask_rgb.shape}, expected an RGB (H, W, 3) colour mask")
    m = mask_rgb.astype(np.uint32)
    key = (m[..., 0] << 16) | (m[..., 1] << 8) | m[..., 2]
    keys = np.array([(r << 16) | (g << 8) | b for (r, g, b) in DUBAI_PALETTE], np.uint32)
    vals = np.array([IGNORE if c is None or (c == "water" and water == "ignore") else WORLD_CLASSES.index(c)
                     for c in DUBAI_PALETTE.values()], np.uint8)
    order = np.argsort(keys)
    keys, vals = keys[order], vals[order]
    pos = np.clip(np.searchsorted(keys, key), 0, len(keys) - 1)
    ok = keys[pos] == key
    if not ok.all():
        bad_keys, counts = np.unique(key[~ok], return_counts=True)
        top = int(np.argmax(counts))
        k = int(bad_keys[top])
        r, c = np.argwhere(key == k)[0]
        known = ", ".join(f"#{a:02X}{b:02X}{d:02X}" for (a, b, d) in DUBAI_PALETTE)
        raise FormatError(
            f"{path}: unknown mask colour #{k >> 16:02X}{(k >> 8) & 255:02X}{k & 255:02X} on {int(counts[top])} pixel(s), "
            f"first at row {int(r)}, col {int(c)} ({len(bad_keys)} unknown colour(s), {int((~ok).sum())} pixels in all); "
            f"expected one of {known}")
    return vals[pos]


def convert_dubai(image_path: PathLike, mask_path: PathLike, mpp: float = 1.0,
                  water: str = "keep") -> tuple[SemanticMap, np.ndarray]:
    """Read a Dubai tile: (SemanticMap with WORLD_CLASSES at ``mpp`` m/px, (H, W, 3) uint8 RGB image)."""
    if not mpp > 0:
        raise ValueError(f"mpp={mpp!r}, expected a positive number (m/px)")
    rgb = read_image_rgb(image_path)
    mask = read_image_rgb(mask_path)
    if mask.shape != rgb.shape:
        raise FormatError(f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]} px but the image {image_path} is "
                          f"{rgb.shape[1]}x{rgb.shape[0]}, expected the same size")
    labels = decode_palette_mask(mask, mask_path, water)
    # water ignored: the four satellite classes (the same ids), not an empty water class that the
    # localizer's mapping (water: auto) would send the UAV's water to
    return SemanticMap(labels, float(mpp), WORLD_CLASSES if water == "keep" else SAT_CLASSES), rgb


def write_dubai(out_path: PathLike, image_path: PathLike, mask_path: PathLike, mpp: float = 1.0,
                water: str = "keep") -> tuple[SemanticMap, np.ndarray]:
    """Convert and write ``NAME.png`` + ``NAME.yaml`` and the RGB image beside it as ``NAME_rgb.png``."""
    smap, rgb = convert_dubai(image_path, mask_path, mpp, water)
    out = Path(out_path)
    write_map(out, smap, extra={"source": f"{Path(image_path).name} + {Path(mask_path).name}", "attribution": ATTRIBUTION})
    write_png(out.with_name(out.stem + "_rgb.png"), rgb)
    return smap, rgb


def vendored_tile8() -> tuple[Path, Path]:
    """The vendored tile 8 part 3's image and mask paths; a clear error where they are absent.

    They live in the source checkout's ``data/dubai/``, which a built (non-editable) package lacks.
    """
    missing = [p.name for p in (TILE8_IMAGE, TILE8_MASK) if not p.is_file()]
    if missing:
        raise FileNotFoundError(
            f"vendored Dubai tile not found: {', '.join(missing)} missing in {DATA_DIR}. It comes with a source "
            "checkout of swapf (data/dubai/), not with a built package: install the checkout with "
            "`pip install -e .`, or convert a tile of your own (swapf synth dubai --image IMG --mask MASK)")
    return TILE8_IMAGE, TILE8_MASK


def load_dubai_tile8(mpp: float = 1.0, water: str = "keep") -> tuple[SemanticMap, np.ndarray]:
    """The vendored Dubai tile 8 part 3 (2149 x 1479 px): (SemanticMap WORLD_CLASSES, RGB image)."""
    return convert_dubai(*vendored_tile8(), mpp, water)


def building_heights(smap: SemanticMap, rng: np.random.Generator, lo: int = 4, hi: int = 12,
                     class_name: str = "building") -> np.ndarray:
    """(H, W) uint8 heights: one random whole-metre height in [lo, hi] per connected building blob.

    Real maps (Dubai) have no heights; this gives their buildings plausible walls when rendering.
    """
    import cv2

    if class_name not in smap.classes:
        return np.zeros(smap.labels.shape, np.uint8)
    b = (smap.labels == smap.classes.index(class_name)).astype(np.uint8)
    n, cc = cv2.connectedComponents(b, connectivity=4)
    hts = rng.integers(lo, hi + 1, n).astype(np.uint8)
    hts[0] = 0
    return hts[cc]
