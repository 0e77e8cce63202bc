"""Datasets: RGB palettes and remapping, seeded crops, clear errors for bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from localize.formats import FormatError, write_png
from localize.schema import from_dict
from seg.config import SegConfig
from seg.data import EpochSampler, MaskDecoder, TileDataset, TrainDataset, build_datasets, find_pairs
from seg.toydata import write_toy_dataset

PALETTE = ["#3C1098", "#8429F6", "#E2A929"]


def rgb_cfg(root, **data) -> SegConfig:
    return from_dict(SegConfig, {
        "run": "t", "classes": ["building", "ground"],
        "data": {"root": str(root), "train": ["train"], "val": ["train"], "mask_format": "rgb",
                 "palette": {"#3C1098": "building", "#8429F6": "ground", "#E2A929": "water", "#000000": None},
                 "source_classes": ["building", "ground", "water"], "remap": {"water": None},
                 "crop_size": 32, "val_tile": 24, **data},
        "augment": {"affine_p": 0.5, "scale": [0.8, 1.2], "rotate_deg": 90, "hflip": 0.5, "noise": 0.5, "blur": 0.5,
                    "brightness_contrast": 0.5},
    })


def test_rgb_palette_and_remap(tmp_path):
    write_toy_dataset(tmp_path / "train", 2, 32, 3, rgb_palette=PALETTE)
    cfg = rgb_cfg(tmp_path)
    dec = MaskDecoder(cfg)
    m = dec.read(tmp_path / "train" / "masks" / "000.png")
    assert set(np.unique(m).tolist()) <= {0, 1, 255}
    # water (source class 2) -> ignore
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 0] = (0xE2, 0xA9, 0x29)
    rgb[0, 1] = (0x3C, 0x10, 0x98)
    rgb[1, :] = (0x84, 0x29, 0xF6)
    assert dec.lut[dec.decode_rgb(rgb)].tolist() == [[255, 0], [1, 1]]


def test_unknown_mask_colour_is_an_error(tmp_path):
    write_toy_dataset(tmp_path / "train", 1, 32, 3, rgb_palette=PALETTE)
    bad = np.zeros((32, 32, 3), np.uint8)
    bad[3, 3] = (1, 2, 3)
    write_png(tmp_path / "train" / "masks" / "000.png", bad)
    ds, _ = build_datasets(rgb_cfg(tmp_path))
    with pytest.raises(FormatError) as e:
        ds[0]
    msg = str(e.value)
    assert "000.png" in msg and "#010203" in msg and "#3C1098: building" in msg


def test_corrupt_image_is_an_error(tmp_path):
    write_toy_dataset(tmp_path / "train", 1, 32, 3, rgb_palette=PALETTE)
    (tmp_path / "train" / "images" / "000.png").write_bytes(b"not a png at all")
    with pytest.raises(FormatError, match=r"000\.png.*cannot decode"):
        build_datasets(rgb_cfg(tmp_path))  # validation tiling reads the image size


def test_index_mask_with_unknown_id_is_an_error(tmp_path):
    write_toy_dataset(tmp_path / "train", 1, 32, 3)
    m = np.zeros((32, 32), np.uint8)
    m[0, 0] = 7
    write_png(tmp_path / "train" / "masks" / "000.png", m)
    cfg = from_dict(SegConfig, {"run": "t", "classes": ["a", "b", "c"], "data": {"root": str(tmp_path), "train": ["train"], "crop_size": 32}})
    ds, _ = build_datasets(cfg)
    with pytest.raises(FormatError, match=r"000\.png.*\[7\].*0\.\.2 or 255"):
        ds[0]


def test_missing_folders_and_masks(tmp_path):
    cfg = rgb_cfg(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="data.root"):
        build_datasets(cfg)
    (tmp_path / "train" / "images").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"masks.*data.mask_dir"):
        build_datasets(rgb_cfg(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"tile9.*data.train"):
        find_pairs(tmp_path, ["tile9"], "images", "masks", "train")
    write_toy_dataset(tmp_path / "train", 2, 32, 3, rgb_palette=PALETTE)
    (tmp_path / "train" / "masks" / "001.png").unlink()
    with pytest.raises(FileNotFoundError, match="no mask for image 001.png"):
        build_datasets(rgb_cfg(tmp_path))


def test_crops_are_seeded_per_epoch_and_index(tmp_path):
    write_toy_dataset(tmp_path / "train", 3, 48, 3, rgb_palette=PALETTE)
    cfg = rgb_cfg(tmp_path, samples_per_epoch=5)
    a = TrainDataset(cfg, find_pairs(tmp_path, ["train"], "images", "masks", "train"))
    b = TrainDataset(cfg, find_pairs(tmp_path, ["train"], "images", "masks", "train"))
    keys = [0, 4, 7, 13]
    from_b = {k: b[k] for k in reversed(keys)}  # another access order: same key -> same sample
    for key in keys:
        (ia, ma), (ib, mb) = a[key], from_b[key]
        assert torch.equal(ia, ib) and torch.equal(ma, mb)
        assert ia.shape == (3, 32, 32) and ia.dtype == torch.uint8 and ma.dtype == torch.int64
    assert not torch.equal(a[0][0], a[5][0])  # epoch 1 differs from epoch 0
    s = EpochSampler(5)
    s.set_epoch(2)
    assert list(s) == [10, 11, 12, 13, 14]


def test_tiles_cover_every_pixel_once(tmp_path):
    write_toy_dataset(tmp_path / "train", 1, 50, 3, rgb_palette=PALETTE)
    cfg = rgb_cfg(tmp_path)
    ds = TileDataset(cfg, find_pairs(tmp_path, ["train"], "images", "masks", "val"))
    assert len(ds) == 9  # ceil(50 / 24) ** 2
    full = MaskDecoder(cfg).read(tmp_path / "train" / "masks" / "000.png")
    # put the tiles back where the index says they came from: the original mask, each pixel once
    t = ds.tile
    canvas = np.full((3 * t, 3 * t), 255, np.int64)
    seen = np.zeros((3 * t, 3 * t), np.int64)
    for j, (_, m) in enumerate(ds):
        _, y, x = ds.index[j]
        canvas[y:y + t, x:x + t] = np.asarray(m)
        seen[y:y + t, x:x + t] += 1
    assert (seen == 1).all()
    np.testing.assert_array_equal(canvas[:50, :50], full)
    assert (canvas[50:, :] == 255).all() and (canvas[:, 50:] == 255).all()  # padding is ignore
