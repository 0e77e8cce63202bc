"""Datasets over folder pairs ``<root>/<entry>/images`` + ``<root>/<entry>/masks`` (paired by file stem).

Masks are single-channel class-id PNGs (``mask_format: index``) or RGB colour masks decoded with the
config's palette (``rgb``); both go through the class remapping of the config to the run's classes,
255 = ignore. Any colour or id the config does not name is an error naming the file.

Training samples are random crops, reproducible per ``(seed, epoch, index)`` whatever the number of
workers or a resume: :class:`EpochSampler` yields keys ``epoch * length + i`` and the dataset derives
every random choice from the key. Each image is drawn equally often (``data.sample_by: image``) or in
proportion to its area (``area``); the crop lies anywhere inside the image, or an image smaller than the
crop anywhere inside the crop, so every part of an image is seen.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from localize.formats import FormatError, read_image_rgb, read_label_png
from localize.resample import systematic
from localize.taxonomy import IGNORE, mapping_lut
from seg.augment import build_train_transform, precrop_size, seed_aug
from seg.config import SegConfig

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


# --------------------------------------------------------------------------- masks
class MaskDecoder:
    """Reads a mask file and returns ``(H, W) uint8`` ids of the run's classes (255 = ignore)."""

    def __init__(self, cfg: SegConfig):
        d = cfg.data
        self.format = d.mask_format
        src = cfg.source_classes
        mapping = {c: (d.remap[c] if c in d.remap else c) for c in src}
        self.lut = mapping_lut(src, cfg.classes, mapping, source="data.remap")
        self.n_source = len(src)
        self.palette: dict[int, int] = {}
        for colour, name in d.palette.items():
            rgb = int(colour[1:], 16)
            self.palette[rgb] = IGNORE if name is None else src.index(name)
        self.palette_text = ", ".join(f"{c}: {n if n is not None else 'ignored'}" for c, n in d.palette.items())

    def read(self, path: Path) -> np.ndarray:
        if self.format == "index":
            return self.lut[read_label_png(path, self.n_source, what="mask")]
        return self.lut[self.decode_rgb(read_image_rgb(path), path)]

    def decode_rgb(self, rgb: np.ndarray, path: Path | str = "<mask>") -> np.ndarray:
        """``(H, W, 3) uint8`` colour mask -> ``(H, W) uint8`` source class ids via the palette."""
        code = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
        values, inverse = np.unique(code.ravel(), return_inverse=True)
        unknown = [int(v) for v in values if int(v) not in self.palette]
        if unknown:
            names = ", ".join(f"#{v:06X}" for v in unknown[:6])
            raise FormatError(f"{path}: mask colour(s) {names}{' ...' if len(unknown) > 6 else ''} not in data.palette; expected only {self.palette_text}")
        ids = np.array([self.palette[int(v)] for v in values], dtype=np.uint8)
        return ids[inverse].reshape(code.shape)


def _read_training_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; an image deeper than 8 bits (a 16-bit PNG of 12-bit satellite data) is stretched
    by its own percentiles as segment-map reads one (OpenCV's top 8 bits left 12-bit data nearly black, so
    the net trained on images unlike those it later segments). Silent: :func:`build_datasets` says it once."""
    import cv2

    from localize.formats import decode_image_file, stretch_to_uint8

    raw = decode_image_file(path, cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH | cv2.IMREAD_IGNORE_ORIENTATION)
    rgb = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)
    return rgb if rgb.dtype == np.uint8 else stretch_to_uint8(rgb, path, note=False)


def _note_deep_images(pairs: Sequence[tuple[Path, Path]]) -> None:
    """One note (in the launching process, not in every loader worker) when the first image is deeper than 8 bits."""
    import cv2

    try:  # the bytes through Python (cv2.imread crashes on a path that is not valid UTF-8)
        raw = cv2.imdecode(np.fromfile(pairs[0][0], np.uint8),
                           cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH | cv2.IMREAD_IGNORE_ORIENTATION)
    except (OSError, cv2.error):  # reading the pair reports it
        raw = None
    if raw is not None and raw.dtype != np.uint8:
        print(f"note: {pairs[0][0]} holds {raw.dtype} values: images deeper than 8 bits are stretched to 8 bits, each by "
              "its own 0.5th-99.5th percentiles (as swapf segment-map reads one)", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- pairs
def find_pairs(root: Path, entries: Sequence[str], image_dir: str, mask_dir: str, split: str,
               option: Optional[str] = None) -> list[tuple[Path, Path]]:
    """``[(image, mask), ...]`` over ``root/entry/{image_dir,mask_dir}`` for each entry of a split.
    ``option``: the command-line option that named the folders (errors name it instead of ``data.*``)."""
    root = Path(root)
    if not root.is_dir():
        where = f"{option} {root / entries[0]}" if option and entries else "data.root"
        found = "is a file, expected a folder" if root.exists() else "not found"
        raise FileNotFoundError(f"{where}: folder {root.resolve()} {found}")
    pairs: list[tuple[Path, Path]] = []
    for entry in entries:
        base = root / entry
        idir, mdir = base / image_dir, base / mask_dir
        for d, key in ((base, None), (idir, "data.image_dir"), (mdir, "data.mask_dir")):
            if not d.is_dir():
                found = "is a file, expected a folder" if d.exists() else "folder not found"
                if option:
                    why = f"{option} {base}" + (f", whose {key} is {d.name!r}" if key else "")
                else:
                    why = f"{key or f'data.{split}'} entry {entry!r}"
                raise FileNotFoundError(f"{d}: {found} ({why}); expected {base}/{image_dir} and {base}/{mask_dir}")
        images = list(_by_stem(idir).values())
        if not images:
            raise FileNotFoundError(f"{idir}: no images ({'/'.join(IMAGE_SUFFIXES)}) found")
        masks = _by_stem(mdir)
        for img in images:
            if img.stem not in masks:
                raise FileNotFoundError(f"{mdir}: no mask for image {img.name} (expected {img.stem}.png)")
            pairs.append((img, masks[img.stem]))
    return pairs


def _by_stem(folder: Path) -> dict[str, Path]:
    """The folder's image files by name without the suffix, in name order. macOS' '._NAME' resource forks are
    not images; two files of one name (000.jpg, 000.png) cannot be told apart by pairing: an error, not the
    one listed last."""
    seen: dict[str, Path] = {}
    for f in sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith("._")):
        if f.stem in seen:
            raise ValueError(f"{folder}: {seen[f.stem].name} and {f.name} share the name {f.stem!r}; expected one file "
                             "per name (images and masks are paired by name without the suffix)")
        seen[f.stem] = f
    return seen


def check_dataset_classes(cfg: SegConfig, folders: Sequence[Path], key: str) -> None:
    """A dataset folder's ``classes.yaml`` (written by ``swapf synth dataset``: mask value = index in its
    ``classes``) must name the classes the config reads index masks as (``data.source_classes``, by
    default ``classes``): another dataset's masks would be scored, or trained, as the wrong classes."""
    if cfg.data.mask_format != "index":
        return
    from localize.schema import safe_load

    want = cfg.source_classes
    for folder in folders:
        p = Path(folder) / "classes.yaml"
        if not p.is_file():
            continue
        try:
            meta = safe_load(p.read_text(encoding="utf-8"))
        except Exception as e:  # noqa: BLE001 - any unreadable file: say which
            raise FormatError(f"{p}: cannot read it ({e})") from None
        got = meta.get("classes") if isinstance(meta, dict) else None
        if not (isinstance(got, list) and all(isinstance(c, str) for c in got)):
            # a file that names no classes would skip the check without a word
            raise FormatError(f"{p}: expected a 'classes' list of class names (as swapf synth writes: classes: "
                              "[a, b, ...]), the names of the masks' ids in order")
        if list(got) != list(want):
            raise FormatError(f"{p}: the masks' classes are {list(got)}, but {key} reads mask values as {list(want)} "
                              "(data.source_classes, default: classes); set data.source_classes (and data.remap) to "
                              "the dataset's classes, or use a dataset of this run's classes")


class _PairStore:
    """Reads (and optionally caches) image/mask pairs, checking that their sizes agree."""

    def __init__(self, pairs: Sequence[tuple[Path, Path]], decoder: MaskDecoder, cache: bool):
        self.pairs = list(pairs)
        self.decoder = decoder
        self.cache: Optional[dict[int, tuple[np.ndarray, np.ndarray]]] = {} if cache else None
        #: without the cache, the last pair read (validation and evaluation read an image's tiles in a row:
        #: each tile decoded the whole image again)
        self._last: Optional[tuple[int, tuple[np.ndarray, np.ndarray]]] = None

    def __len__(self) -> int:
        return len(self.pairs)

    def get(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        if self.cache is not None and i in self.cache:
            return self.cache[i]
        if self._last is not None and self._last[0] == i:  # the image just read: the tiles of one image in a row
            return self._last[1]
        ip, mp = self.pairs[i]
        img = _read_training_image(ip)
        mask = self.decoder.read(mp)
        if img.shape[:2] != mask.shape:
            raise FormatError(f"{mp}: mask is {mask.shape[1]}x{mask.shape[0]}, expected the size of {ip.name} ({img.shape[1]}x{img.shape[0]})")
        if self.cache is not None:
            self.cache[i] = (img, mask)
        else:
            self._last = (i, (img, mask))
        return img, mask

    def fill(self) -> None:
        """Decode every pair into the cache now (when caching). Loader workers are forked from this
        process and are rebuilt every epoch: filled here, they share one decoded copy; filled by the
        workers themselves, each would decode every image again each epoch."""
        if self.cache is not None:
            for i in range(len(self.pairs)):
                self.get(i)

    def size(self, i: int) -> tuple[int, int]:
        """``(height, width)`` of image ``i``, from its header (the pixels are read by :meth:`get`)."""
        from PIL import Image, UnidentifiedImageError

        if self.cache is not None and i in self.cache:
            return self.cache[i][1].shape  # type: ignore[return-value]
        path = self.pairs[i][0]
        try:
            with Image.open(path) as im:
                w, h = im.size
        except (UnidentifiedImageError, OSError, ValueError) as e:
            raise FormatError(f"{path}: cannot decode image (corrupt or not an image): {e}") from None
        return h, w


def _to_tensors(img: np.ndarray, mask: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))), torch.from_numpy(mask.astype(np.int64))


# --------------------------------------------------------------------------- datasets
class TrainDataset(Dataset):
    """Random augmented crops: key ``epoch * len + i`` -> ``(image (3, c, c) uint8, mask (c, c) int64)``."""

    def __init__(self, cfg: SegConfig, pairs: Sequence[tuple[Path, Path]]):
        self.store = _PairStore(pairs, MaskDecoder(cfg), cfg.data.cache)
        self.crop = cfg.data.crop_size
        self.region = precrop_size(cfg.augment, self.crop)
        self.transform = build_train_transform(cfg.augment, self.crop)
        self.seed = cfg.seed
        self.length = cfg.data.samples_per_epoch or len(self.store)
        areas = np.array([h * w for h, w in map(self.store.size, range(len(self.store)))], dtype=np.float64)
        #: per-image draw probabilities; None = every image equally often (equal areas, or sample_by: image)
        self.p = None if cfg.data.sample_by == "image" or np.all(areas == areas[0]) else areas / areas.sum()
        self._epoch_images: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return self.length

    def _image_for(self, epoch: int, i: int) -> int:
        n = len(self.store)
        if self.p is None:  # a fresh permutation of the images per block of n samples
            block, j = divmod(i, n)
            return int(np.random.default_rng([self.seed, epoch, block, 7]).permutation(n)[j])
        if epoch not in self._epoch_images:  # systematic draw in proportion to area, in random order
            rng = np.random.default_rng([self.seed, epoch, 8])
            self._epoch_images = {epoch: rng.permutation(systematic(self.p, self.length, rng))}
        return int(self._epoch_images[epoch][i])

    def __getitem__(self, key: int):
        epoch, i = divmod(int(key), self.length)
        img, mask = self.store.get(self._image_for(epoch, i))
        rng = np.random.default_rng([self.seed, epoch, i])
        img, mask = _random_region(img, mask, self.crop, self.region, rng)
        seed_aug(self.transform, int(rng.integers(0, 2**31 - 1)))
        out = self.transform(image=img, mask=mask)
        return _to_tensors(out["image"], out["mask"])


def _random_region(img: np.ndarray, mask: np.ndarray, crop: int, side: int, rng: np.random.Generator):
    """A ``side`` x ``side`` region centred on a random ``crop`` x ``crop`` window, padded (image 0, mask 255).

    The window lies anywhere inside the image, or, along a side shorter than ``crop``, holds the image
    anywhere inside it; the region's margin of ``(side - crop) // 2`` around it (what the affine warp may
    rotate into view) is cut from the image where it has pixels there.
    """
    h, w = mask.shape
    y = int(rng.integers(min(0, h - crop), max(0, h - crop) + 1)) - (side - crop) // 2
    x = int(rng.integers(min(0, w - crop), max(0, w - crop) + 1)) - (side - crop) // 2
    if 0 <= y and 0 <= x and y + side <= h and x + side <= w:
        return np.ascontiguousarray(img[y:y + side, x:x + side]), np.ascontiguousarray(mask[y:y + side, x:x + side])
    out_img = np.zeros((side, side) + img.shape[2:], dtype=img.dtype)
    out_mask = np.full((side, side), IGNORE, dtype=mask.dtype)
    y0, y1, x0, x1 = max(y, 0), min(y + side, h), max(x, 0), min(x + side, w)
    out_img[y0 - y:y1 - y, x0 - x:x1 - x] = img[y0:y1, x0:x1]
    out_mask[y0 - y:y1 - y, x0 - x:x1 - x] = mask[y0:y1, x0:x1]
    return out_img, out_mask


def _tile_starts(n: int, t: int) -> list[tuple[int, int]]:
    """(start, first pixel owned) of the ``t``-pixel tiles along a side of ``n``: every ``t`` pixels, the
    last one flush with the border (overlapping its neighbour, whose pixels it does not own)."""
    if n <= t:
        return [(0, 0)]
    out = [(y, y) for y in range(0, n - t + 1, t)]
    if n % t:
        out.append((n - t, out[-1][0] + t))
    return out


class TileDataset(Dataset):
    """Whole images cut into ``tile`` x ``tile`` pieces that count every pixel once.

    The last tile of a row or column is flush with the image border, overlapping its neighbour, with the
    pixels its neighbour owns masked (ignore): the net sees image content everywhere, as in inference,
    not a padded border. Only an image smaller than the tile is padded (ignore in the mask): with the
    colour that normalizes to about 0, as :class:`seg.models.SegModel` pads, so its scores are nearly those
    of ``predict`` on the image itself (``normalize: dataset``: the mean colour rounded to whole values;
    ``image``: the image's own mean colour, which keeps its mean but narrows its spread a little)."""

    def __init__(self, cfg: SegConfig, pairs: Sequence[tuple[Path, Path]], tile: Optional[int] = None):
        self.store = _PairStore(pairs, MaskDecoder(cfg), cfg.data.cache)
        self.tile = tile or cfg.data.val_tile
        self.pad_mean = None if cfg.model.normalize == "image" else np.asarray(cfg.model.mean, np.float64)
        self.index: list[tuple[int, int, int, int, int]] = []  # image, y, x, first owned row / column
        for k in range(len(self.store)):
            h, w = self.store.size(k)
            for y, oy in _tile_starts(h, self.tile):
                for x, ox in _tile_starts(w, self.tile):
                    self.index.append((k, y, x, oy, ox))

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, j: int):
        k, y, x, oy, ox = self.index[j]
        img, mask = self.store.get(k)
        t = self.tile
        im, ms = img[y:y + t, x:x + t], mask[y:y + t, x:x + t]
        if oy > y or ox > x:
            ms = ms.copy()
            ms[: oy - y] = IGNORE
            ms[:, : ox - x] = IGNORE
        if ms.shape != (t, t):
            ph, pw = t - ms.shape[0], t - ms.shape[1]
            mean = self.pad_mean if self.pad_mean is not None else img.reshape(-1, img.shape[-1]).mean(0)
            full = np.empty((t, t, im.shape[2]), im.dtype)
            full[:] = np.clip(np.rint(mean), 0, 255).astype(im.dtype)
            full[:im.shape[0], :im.shape[1]] = im
            im = full
            ms = np.pad(ms, ((0, ph), (0, pw)), constant_values=IGNORE)
        return _to_tensors(im, ms)


class EpochSampler(Sampler[int]):
    """Yields ``epoch * length + i`` for ``i`` in ``range(length)``.

    The epoch is given at construction (the train loader is rebuilt every epoch, which also holds
    under DDP, where Lightning wraps this sampler) and updated by Lightning's ``set_epoch``.
    """

    def __init__(self, length: int, epoch: int = 0):
        self.length = length
        self.epoch = int(epoch)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.length

    def __iter__(self):
        base = self.epoch * self.length
        return iter(range(base, base + self.length))


def _check_some_labelled(pairs: Sequence[tuple[Path, Path]], decoder: MaskDecoder, key: str, probe: int = 32) -> None:
    """A training set whose masks (after the class mapping) are all ignore trained at loss 0 and saved the
    weights as a finished run: an error before the run. Up to ``probe`` masks spread over the set are read;
    all of them only when those are all ignore."""
    from localize.taxonomy import IGNORE

    order = [pairs[int(i)][1] for i in np.unique(np.linspace(0, len(pairs) - 1, min(probe, len(pairs))).astype(int))]
    probed = set(order)
    rest = [m for _, m in pairs if m not in probed]
    for m in order + rest:
        if (decoder.read(m) != IGNORE).any():
            return
    raise ValueError(f"{key}: every pixel of the {len(pairs)} training mask(s) is ignore (255, or a class the config "
                     "maps to null); expected labelled pixels to learn from (check data.remap, data.palette, classes)")


def build_datasets(cfg: SegConfig) -> tuple[TrainDataset, Optional[TileDataset]]:
    """The training and (when ``data.val`` is set) validation datasets of a run."""
    root = cfg.data.resolve_root()
    if not cfg.data.train:
        raise ValueError("data.train: empty, expected a list of folders under data.root holding images/ and masks/")
    check_dataset_classes(cfg, [root / e for e in [*cfg.data.train, *cfg.data.val]], "the config")
    pairs = find_pairs(root, cfg.data.train, cfg.data.image_dir, cfg.data.mask_dir, "train")
    _check_some_labelled(pairs, MaskDecoder(cfg), "data.train")
    _note_deep_images(pairs)
    train = TrainDataset(cfg, pairs)
    val = None
    if cfg.data.val:
        val = TileDataset(cfg, find_pairs(root, cfg.data.val, cfg.data.image_dir, cfg.data.mask_dir, "val"))
    return train, val


def steps_per_epoch(n_samples: int, batch_size: int, world_size: int = 1, accumulate: int = 1) -> int:
    """Optimizer steps in one epoch (DataLoader without drop_last, distributed sampler padding)."""
    per_rank = math.ceil(n_samples / max(1, world_size))
    return max(1, math.ceil(math.ceil(per_rank / batch_size) / accumulate))
