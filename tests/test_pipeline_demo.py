"""The demo's pieces that can be checked quickly: its training frames never come from tile 8."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from localize.formats import Camera, read_image_rgb, read_label_png
from localize.taxonomy import IGNORE, UAV_CLASSES
from pipelines import demo
from pipelines.demo_data import DUBAI_ROOT, dubai_pairs, write_dubai_uav_split


def test_demo_trains_on_other_tiles_than_it_localizes_on():
    assert 8 not in demo.TRAIN_TILES
    from pipelines.config import load_pipeline_config
    from seg.config import load_seg_config

    seg = load_seg_config(str(demo.SEG_CONFIG))
    pipe = load_pipeline_config(str(demo.PIPE_CONFIG))
    assert seg.classes == pipe.segment.classes == list(UAV_CLASSES)
    assert pipe.segment.checkpoint.rstrip("/").endswith(seg.run)
    assert pipe.localize.mapping["water"] == "water"  # the tile 8 map keeps water (documented in the config)


@pytest.mark.skipif(not (DUBAI_ROOT / "tile2").is_dir(), reason="../shared/data/dubai-mbrsc not present")
def test_dubai_uav_split_renders_frames_and_masks(tmp_path):
    pairs = dubai_pairs(DUBAI_ROOT, [2])[:2]
    out = write_dubai_uav_split(tmp_path / "train", pairs, 6, seed=0, camera=Camera(64, 64, 60.0),
                                altitude=(100.0, 120.0), progress=False)
    rows = list(csv.DictReader(open(out / "index.csv")))
    assert len(rows) == 6 and all(r["part"].startswith("tile2/") for r in rows)
    for r in rows:
        img = read_image_rgb(out / "images" / r["file"])
        mask = read_label_png(out / "masks" / r["file"], len(UAV_CLASSES))
        assert img.shape == (64, 64, 3) and mask.shape == (64, 64)
        assert np.all((mask < len(UAV_CLASSES)) | (mask == IGNORE))
    first = (out / "index.csv").stat().st_mtime_ns
    write_dubai_uav_split(out, pairs, 6, seed=0, camera=Camera(64, 64, 60.0), progress=False)  # complete: not redone
    assert (out / "index.csv").stat().st_mtime_ns == first
    with pytest.raises(FileNotFoundError, match="tile99"):
        dubai_pairs(DUBAI_ROOT, [99])
