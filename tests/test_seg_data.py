"""Datasets: RGB palettes and remapping, seeded crops, clear errors for bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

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
    with pytest.raises(FormatError) as e:  # before training: the first masks are probed when the dataset is built
        build_datasets(rgb_cfg(tmp_path))
    msg = str(e.value)
    assert "000.png" in msg and "#010203" in msg and "#3C1098: building" in msg and "#000000: ignored" in msg


def test_corrupt_image_is_an_error(tmp_path):
    write_toy_dataset(tmp_path / "train", 1, 32, 3, rgb_palette=PALETTE)
    (tmp_path / "train" / "images" / "000.png").write_bytes(b"not a png at all")
    with pytest.raises(FormatError, match=r"000\.png.*cannot decode"):
        build_datasets(rgb_cfg(tmp_path))  # validation tiling reads the image size


def test_truncated_jpeg_is_an_error(tmp_path):
    """OpenCV decodes a truncated JPEG with a warning and grey rows; it must be an error instead."""
    import cv2

    from localize.formats import read_image_rgb

    img = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "ok.jpg"), img)
    assert read_image_rgb(tmp_path / "ok.jpg").shape == (64, 64, 3)
    data = (tmp_path / "ok.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 3])
    with pytest.raises(FormatError, match=r"cut\.jpg: truncated JPEG"):
        read_image_rgb(tmp_path / "cut.jpg")


def test_index_mask_with_unknown_id_is_an_error(tmp_path):
    write_toy_dataset(tmp_path / "train", 1, 32, 3)
    m = np.zeros((32, 32), np.uint8)
    m[0, 0] = 7
    write_png(tmp_path / "train" / "masks" / "000.png", m)
    cfg = from_dict(SegConfig, {"run": "t", "classes": ["a", "b", "c"], "data": {"root": str(tmp_path), "train": ["train"], "crop_size": 32}})
    with pytest.raises(FormatError, match=r"000\.png.*\[7\].*0\.\.2 or 255"):
        build_datasets(cfg)  # the first masks are probed when the dataset is built


def test_a_dataset_whose_classes_yaml_names_other_classes_is_refused(tmp_path):
    """swapf synth dataset writes classes.yaml (mask value = index in it): masks of other classes would be
    trained or scored as the config's classes."""
    write_toy_dataset(tmp_path / "train", 1, 32, 3)
    cfg = from_dict(SegConfig, {"run": "t", "classes": ["a", "b", "c"], "data": {"root": str(tmp_path), "train": ["train"], "crop_size": 32}})
    (tmp_path / "train" / "classes.yaml").write_text("classes: [a, b, c]\nignore_index: 255\n")
    build_datasets(cfg)  # the same classes: fine
    (tmp_path / "train" / "classes.yaml").write_text("classes: [building, ground, road]\nignore_index: 255\n")
    with pytest.raises(FormatError, match=r"classes.yaml: the masks' classes are \['building', 'ground', 'road'\], but the "
                                          r"config reads mask values as \['a', 'b', 'c'\]"):
        build_datasets(cfg)


def test_missing_folders_and_masks(tmp_path):
    cfg = rgb_cfg(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match=r"data\.root.*nowhere|nowhere.*data\.root"):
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
    # ... for the same image too: keys 0 and 5 above may draw different images (review finding)
    write_toy_dataset(tmp_path / "one", 1, 48, 3, rgb_palette=PALETTE)
    one = TrainDataset(cfg, find_pairs(tmp_path, ["one"], "images", "masks", "train"))
    assert not torch.equal(one[0][0], one[5][0]) and torch.equal(one[0][0], one[0][0])
    s = EpochSampler(5)
    s.set_epoch(2)
    assert list(s) == [10, 11, 12, 13, 14]


def test_tiles_cover_every_pixel_once_and_hold_only_image_pixels(tmp_path):
    """50 px at 24 px tiles: starts 0, 24 and 26 (flush with the border); the last tile's first 22 rows /
    columns belong to its neighbour (ignore), so every labelled pixel counts once, and no tile holds
    padding (the net sees the image, as in inference)."""
    write_toy_dataset(tmp_path / "train", 1, 50, 3, rgb_palette=PALETTE)
    cfg = rgb_cfg(tmp_path)
    ds = TileDataset(cfg, find_pairs(tmp_path, ["train"], "images", "masks", "val"))
    assert len(ds) == 9 and ds.tile == 24
    full = MaskDecoder(cfg).read(tmp_path / "train" / "masks" / "000.png")
    img = np.asarray(Image.open(tmp_path / "train" / "images" / "000.png").convert("RGB"))
    t = ds.tile
    canvas = np.full((50, 50), 255, np.int64)
    seen = np.zeros((50, 50), np.int64)
    for j, (im, m) in enumerate(ds):
        _, y, x, _, _ = ds.index[j]
        assert y + t <= 50 and x + t <= 50  # inside the image: no padding
        np.testing.assert_array_equal(np.asarray(im).transpose(1, 2, 0), img[y:y + t, x:x + t])
        m = np.asarray(m)
        own = m != 255
        canvas[y:y + t, x:x + t][own] = m[own]
        seen[y:y + t, x:x + t] += own
    labelled = full != 255
    assert (seen[labelled] == 1).all() and (seen[~labelled] == 0).all()
    np.testing.assert_array_equal(canvas, full)
    assert sorted({y for _, y, _, _, _ in ds.index}) == [0, 24, 26]


def test_an_image_smaller_than_the_tile_is_one_padded_tile(tmp_path):
    write_toy_dataset(tmp_path / "train", 1, 20, 3, rgb_palette=PALETTE)
    ds = TileDataset(rgb_cfg(tmp_path), find_pairs(tmp_path, ["train"], "images", "masks", "val"), tile=24)
    assert len(ds) == 1
    im, m = ds[0]
    assert im.shape == (3, 24, 24) and (np.asarray(m)[20:] == 255).all() and (np.asarray(m)[:, 20:] == 255).all()
    # padded with the colour the model normalizes to ~0, as SegModel pads (not black): scores match predict()
    pad = np.rint(np.asarray(rgb_cfg(tmp_path).model.mean)).astype(np.uint8)
    im = np.asarray(im)
    assert (im[:, 20:, :] == pad[:, None, None]).all() and (im[:, :, 20:] == pad[:, None, None]).all()


def test_crop_window_lies_in_the_image_or_holds_it():
    """The crop window (the region's centre) covers the image evenly; the margin is padded only off-image."""
    from seg.data import _random_region

    crop, side, m = 32, 48, 8  # side - crop = 2 m: the affine warp's margin
    same = np.arange(32 * 32, dtype=np.int64).reshape(32, 32) % 250
    img = np.repeat(same[..., None], 3, axis=2).astype(np.uint8)
    for seed in range(5):  # an image the size of the crop: the window is the whole image
        ri, rm = _random_region(img, same.astype(np.uint8), crop, side, np.random.default_rng(seed))
        assert ri.shape == (side, side, 3) and rm.shape == (side, side)
        np.testing.assert_array_equal(rm[m:m + crop, m:m + crop], same)
        assert (rm[:m] == 255).all() and (ri[:m] == 0).all()
    yy, xx = np.mgrid[:40, :40].astype(np.uint8)
    coords = np.stack([yy, xx, np.zeros_like(yy)], axis=2)  # each pixel holds its own (row, column)
    starts = set()
    for seed in range(200):  # larger: the window anywhere inside, never padded
        ri, rm = _random_region(coords, np.zeros((40, 40), np.uint8), crop, side, np.random.default_rng(seed))
        y, x = (int(v) for v in ri[m, m, :2])
        np.testing.assert_array_equal(ri[m:m + crop, m:m + crop], coords[y:y + crop, x:x + crop])
        assert (rm[m:m + crop, m:m + crop] == 0).all()
        starts.add((y, x))
    assert {s[0] for s in starts} == set(range(9)) and {s[1] for s in starts} == set(range(9))
    small = np.full((20, 12), 1, np.uint8)
    places = set()
    for seed in range(200):  # smaller: the whole image inside the window, at random places
        _, rm = _random_region(np.zeros((20, 12, 3), np.uint8), small, crop, side, np.random.default_rng(seed))
        ys, xs = np.nonzero(rm == 1)
        assert len(ys) == 20 * 12 and ys.min() >= m and ys.max() < m + crop and xs.min() >= m and xs.max() < m + crop
        places.add((int(ys.min()), int(xs.min())))
    assert len(places) > 50


def _solid_pair(root, name, h, w, colour):
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:] = tuple(int(colour[k:k + 2], 16) for k in (1, 3, 5))
    write_png(root / "images" / f"{name}.png", rgb)
    write_png(root / "masks" / f"{name}.png", rgb)


@pytest.mark.parametrize("sample_by, expected", [("area", (20, 80)), ("image", (50, 50))])
def test_images_are_drawn_in_proportion_to_their_area(tmp_path, sample_by, expected):
    (tmp_path / "train" / "images").mkdir(parents=True)
    (tmp_path / "train" / "masks").mkdir()
    _solid_pair(tmp_path / "train", "small", 32, 32, "#3C1098")  # building, area 1
    _solid_pair(tmp_path / "train", "large", 64, 64, "#8429F6")  # ground, area 4
    cfg = rgb_cfg(tmp_path, samples_per_epoch=100, sample_by=sample_by)
    ds = TrainDataset(cfg, find_pairs(tmp_path, ["train"], "images", "masks", "train"))
    for epoch in (0, 3):
        labels = [int(np.bincount(ds[epoch * 100 + i][1].numpy().ravel(), minlength=256)[:2].argmax()) for i in range(100)]
        assert (labels.count(0), labels.count(1)) == expected
    order0 = [int(ds[i][1].numpy().ravel()[0] == 1) for i in range(100)]
    order1 = [int(ds[100 + i][1].numpy().ravel()[0] == 1) for i in range(100)]
    assert order0 != order1  # each epoch in a fresh order


def test_augmentations_fire_independently_and_reproducibly():
    """Each transform draws from one generator per sample, in turn: with hflip = vflip = 0.5 all four
    flip outcomes occur about equally (with a seed per transform they fired together: both or neither)."""
    import collections

    from seg.augment import build_train_transform, seed_aug
    from seg.config import AugmentConfig

    t = build_train_transform(AugmentConfig(affine_p=0.0, hflip=0.5, vflip=0.5, rot90=0.0), 4)
    m = np.arange(16, dtype=np.uint8).reshape(4, 4)
    img = np.zeros((4, 4, 3), np.uint8)
    kinds = {"none": m, "h": m[:, ::-1], "v": m[::-1], "hv": m[::-1, ::-1]}
    seen = collections.Counter()
    for s in range(400):
        seed_aug(t, s)
        out = t(image=img, mask=m)["mask"]
        seen[next(k for k, v in kinds.items() if np.array_equal(out, v))] += 1
    assert set(seen) == set(kinds) and min(seen.values()) > 60, seen
    again = build_train_transform(AugmentConfig(affine_p=0.0, hflip=0.5, vflip=0.5, rot90=0.0), 4)
    for s in (3, 11):  # a pipeline built afresh gives the same sample for the same seed
        seed_aug(t, s)
        seed_aug(again, s)
        assert np.array_equal(t(image=img, mask=m)["mask"], again(image=img, mask=m)["mask"])


def test_random_scaling_keeps_the_aspect_and_zooms_in_and_out_alike():
    """augment.scale scales both axes by one factor (albumentations drew x and y apart: stretches of up to
    1.8x at [0.75, 1.33]) and, on a log-symmetric range, zooms in about as often as out."""
    from seg.augment import build_train_transform, precrop_size, seed_aug
    from seg.config import AugmentConfig

    cfg = AugmentConfig(affine_p=1.0, scale=(0.5, 2.0), rotate_deg=0.0)
    crop = 96
    side = precrop_size(cfg, crop)
    t = build_train_transform(cfg, crop)
    m = np.zeros((side, side), np.uint8)
    c = side // 2
    m[c - 10 : c + 10, c - 10 : c + 10] = 1  # a 20 x 20 square at the centre
    img = np.zeros((side, side, 3), np.uint8)
    ratios, zooms = [], []
    for s in range(60):
        seed_aug(t, s)
        out = t(image=img, mask=m)["mask"]
        ys, xs = np.nonzero(out == 1)
        h, w = np.ptp(ys) + 1, np.ptp(xs) + 1
        ratios.append(w / h)
        zooms.append(w > 20)
    assert max(abs(np.log(ratios))) < np.log(1.15), max(ratios)  # rounding only
    assert 0.3 < np.mean(zooms) < 0.7


def test_the_strided_loss_labels_each_cell_by_its_majority():
    """loss.stride s: a cell's label is the majority of its labelled pixels, centred where the strided
    logit is (a subsampled pixel sits half a pixel off for an even s), 255 when none is labelled."""
    import torch

    from seg.lightning_module import cell_majority

    m = torch.full((1, 8, 8), 255, dtype=torch.long)
    m[0, 0:4, 0:4] = 2
    m[0, 0, 0] = 1  # a minority pixel, where plain subsampling at (s - 1) // 2 = 1 would not look
    m[0, 4:8, 0:4] = torch.tensor([[0, 0, 1, 1]] * 4)  # a tie: the lower id
    m[0, 0:4, 4:8] = 255
    m[0, 1, 5] = 3  # one labelled pixel in an otherwise ignored cell
    out = cell_majority(m, 4, 4)
    assert out.tolist() == [[[2, 3], [0, 255]]]


def test_cell_majority_matches_a_per_pixel_one_hot_count():
    """The bincount in cell_majority against the plain formulation (one-hot per pixel, mean per cell,
    first maximum), on random masks with ties, ignored pixels, uint8 and int64 ids and sizes that
    leave a remainder."""
    import torch
    import torch.nn.functional as F

    from seg.lightning_module import cell_majority

    def reference(masks, s, k):
        m = masks.long()
        m = torch.where((m >= 0) & (m < k), m, torch.full_like(m, k))
        counts = F.avg_pool2d(F.one_hot(m, k + 1).permute(0, 3, 1, 2).float(), s)[:, :k]
        best = counts.argmax(1)
        top = counts.amax(1, keepdim=True)
        cases[0] += int((((counts == top) & (counts > 0)).sum(1) >= 2).sum())  # cells with a tie
        cases[1] += int((counts.sum(1) == 0).sum())  # cells of ignored pixels only
        return torch.where(counts.sum(1) > 0, best, torch.full_like(best, 255))

    g = torch.Generator().manual_seed(0)
    cases = [0, 0]
    for trial in range(120):
        k, s = int(torch.randint(1, 9, (1,), generator=g)), int(torch.randint(1, 6, (1,), generator=g))
        h, w = int(torch.randint(s, 30, (1,), generator=g)), int(torch.randint(s, 30, (1,), generator=g))
        masks = torch.randint(0, k + 2, (3, h, w), generator=g)
        masks[masks == k + 1] = 255
        masks = masks.to(torch.uint8) if trial % 2 else masks
        got = cell_majority(masks, s, k)
        assert got.shape == (3, h // s, w // s) and torch.equal(got, reference(masks, s, k)), (trial, k, s, h, w)
    assert min(cases) > 0, cases  # the random masks did hold ties and cells of ignored pixels only


def test_cached_images_are_decoded_before_the_loader_workers_fork(tmp_path):
    """data.cache with num_workers > 0: the workers (rebuilt every epoch) each filled their own copy, so
    every epoch decoded every image again; the loader now fills the cache in this process first."""
    from seg.lightning_module import SegDataModule

    write_toy_dataset(tmp_path / "train", 3, 32, 3, rgb_palette=PALETTE)
    cfg = rgb_cfg(tmp_path, cache=True, num_workers=1)
    train, val = build_datasets(cfg)
    assert len(train.store.cache) == 0
    dm = SegDataModule(cfg, train, val)
    loader = dm._loader(train, 2)
    assert len(train.store.cache) == 3 and loader.num_workers == 1
    nocache = rgb_cfg(tmp_path, cache=False, num_workers=1)
    t2, _ = build_datasets(nocache)
    SegDataModule(nocache, t2, None)._loader(t2, 2)
    assert t2.store.cache is None


def test_a_classes_file_that_names_no_classes_is_an_error(tmp_path):
    """classes.yaml without a 'classes' list (names:, a bare list) skipped the check without a word."""
    from seg.data import check_dataset_classes

    write_toy_dataset(tmp_path / "train", 2, 32, 3)
    cfg = from_dict(SegConfig, {"run": "t", "classes": ["a", "b", "c"],
                                "data": {"root": str(tmp_path), "train": ["train"], "crop_size": 32}})
    (tmp_path / "train" / "classes.yaml").write_text("classes: [a, b, c]\n")
    check_dataset_classes(cfg, [tmp_path / "train"], "the run")  # names them: fine
    (tmp_path / "train" / "classes.yaml").write_text("names: [x, y, z]\n")
    with pytest.raises(FormatError, match=r"classes.yaml: expected a 'classes' list of class names"):
        check_dataset_classes(cfg, [tmp_path / "train"], "the run")


def test_the_confusion_csv_quotes_class_names_the_localizer_reads_back(tmp_path):
    """Class names were joined with commas: 'road, paved' split into two columns of the localizer's reader."""
    from localize.swapf.observation import read_confusion
    from seg.metrics import write_confusion

    classes = ["road, paved", 'the "tree"', "water"]
    cm = np.array([[5, 1, 0], [2, 7, 1], [0, 0, 9]])
    write_confusion(cm, classes, tmp_path / "confusion.csv")
    names, matrix = read_confusion(tmp_path / "confusion.csv")
    assert list(names) == classes
    np.testing.assert_array_equal(matrix, cm)


def test_deep_training_images_are_stretched_as_segment_map_reads_them(tmp_path, capsys):
    """A 16-bit PNG of 12-bit data: training read OpenCV's top 8 bits (values 0-15, nearly black) while
    segment-map stretched the same file by its percentiles; both read it one way now."""
    import cv2

    from pipelines.segment_map import read_geo_image

    write_toy_dataset(tmp_path / "train", 2, 32, 3, rgb_palette=PALETTE)
    rng = np.random.default_rng(0)
    for name in ("000", "001"):
        deep = rng.integers(0, 4096, (32, 32, 3)).astype(np.uint16)  # 12 bits in 16
        assert cv2.imwrite(str(tmp_path / "train" / "images" / f"{name}.png"), deep)
    ds, _ = build_datasets(rgb_cfg(tmp_path))
    img, _ = ds.store.get(0)
    ds.store.get(1)
    err = capsys.readouterr().err  # said once, when the dataset is built (not per image, nor per loader worker)
    assert err.count("stretched to 8 bits") == 1 and "000.png holds uint16 values" in err
    path = tmp_path / "train" / "images" / "000.png"
    assert img.dtype == np.uint8 and img.max() > 200  # not 0-15
    np.testing.assert_array_equal(img, read_geo_image(path).rgb)


def test_two_files_of_one_name_are_an_error_and_macos_forks_are_skipped(tmp_path):
    """000.jpg beside 000.png was paired twice with one mask (and 001.png / 001.bmp masks: the last listed
    won); macOS '._000.png' forks stopped training as undecodable images."""
    write_toy_dataset(tmp_path / "train", 2, 32, 3, rgb_palette=PALETTE)
    (tmp_path / "train" / "images" / "._000.png").write_bytes(b"\x00\x05\x16\x07 resource fork")
    (tmp_path / "train" / "masks" / "._000.png").write_bytes(b"\x00\x05\x16\x07 resource fork")
    assert len(find_pairs(tmp_path, ["train"], "images", "masks", "train")) == 2
    write_png(tmp_path / "train" / "masks" / "001.bmp", np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(ValueError, match=r"masks: 001.bmp and 001.png share the name '001'; expected one file per name"):
        find_pairs(tmp_path, ["train"], "images", "masks", "train")


def test_a_training_set_with_no_labelled_pixel_is_an_error(tmp_path):
    """Masks that are all ignore after the mapping (here: every class remapped to null) trained at loss 0."""
    write_toy_dataset(tmp_path / "train", 2, 32, 3, rgb_palette=PALETTE)
    build_datasets(rgb_cfg(tmp_path))  # labelled: fine
    cfg = rgb_cfg(tmp_path, remap={"water": None, "building": None, "ground": None})
    with pytest.raises(ValueError, match=r"data.train: every pixel of the 2 training mask\(s\) is ignore"):
        build_datasets(cfg)


def test_loader_workers_are_forked_on_linux_whatever_pythons_default(tmp_path, monkeypatch):
    """The workers start anew each epoch; Python 3.14 makes forkserver the default on Linux, where each worker
    imports torch again (seconds an epoch: 78 s against 2.8 s for two toy epochs). The loader asks for fork
    there; elsewhere (spawn on macOS and Windows) it keeps the platform's choice."""
    import sys

    from seg.lightning_module import SegDataModule

    write_toy_dataset(tmp_path / "train", 3, 32, 3, rgb_palette=PALETTE)
    cfg = rgb_cfg(tmp_path, num_workers=1)
    train, val = build_datasets(cfg)
    dm = SegDataModule(cfg, train, val)
    loader = dm._loader(train, 2)
    ctx = loader.multiprocessing_context
    if sys.platform.startswith("linux"):
        assert ctx is not None and ctx.get_start_method() == "fork"
    monkeypatch.setattr(sys, "platform", "darwin")
    assert dm._loader(train, 2).multiprocessing_context is None
    assert SegDataModule(rgb_cfg(tmp_path), train, val)._loader(train, 2).multiprocessing_context is None  # no workers


def test_importing_seg_turns_off_albumentations_update_check():
    """seg.data imports albumentations, which asks PyPI for a newer version unless told not to: a caller
    using seg.data directly opened a connection (only seg.training set the variable). The hub setting is
    the caller's own (a notebook may use the hub for other models)."""
    import subprocess
    import sys

    code = ("import os; os.environ.pop('NO_ALBUMENTATIONS_UPDATE', None); os.environ.pop('HF_HUB_OFFLINE', None); "
            "import seg; print(os.environ.get('NO_ALBUMENTATIONS_UPDATE'), os.environ.get('HF_HUB_OFFLINE'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "None"]


def test_validation_tiles_are_split_over_ranks_without_repeats(tmp_path):
    """Under DDP each rank validates its share of the tiles, none twice: Lightning's own sampler pads the
    list by repeating tiles, which the synced confusion matrix (val/mIoU, select: best) then counted."""
    from types import SimpleNamespace

    from seg.lightning_module import SegDataModule

    write_toy_dataset(tmp_path / "train", 3, 32, 3, rgb_palette=PALETTE)
    cfg = rgb_cfg(tmp_path)
    train, _ = build_datasets(cfg)
    val = list(range(5))  # five tiles
    dm = SegDataModule(cfg, train, val)
    shares = []
    for rank in range(2):
        dm.trainer = SimpleNamespace(world_size=2, global_rank=rank)
        shares.append(list(iter(dm.val_dataloader().sampler)))
    assert sorted(shares[0] + shares[1]) == val and all(shares)
    dm.trainer = SimpleNamespace(world_size=1, global_rank=0)
    assert list(iter(dm.val_dataloader().sampler)) == val  # one process: every tile, in order
    # fewer tiles than ranks: every rank needs one (DDP's first forward), so Lightning's padding sampler
    # is left to repeat them (the unrepeated one asserted)
    dm6 = SegDataModule(cfg, train, val)
    dm6.trainer = SimpleNamespace(world_size=6, global_rank=5)
    assert list(iter(dm6.val_dataloader().sampler)) == val
