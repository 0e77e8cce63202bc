"""The demo's training sets over real Dubai tiles: UAV frames for its SegFormer, satellite parts for its U-Net.

The demo localizes over tile 8; its segmenter is trained only on frames rendered over *other* areas
(tiles 1-7 of ``../shared/data/dubai-mbrsc``), so the demo measures generalization to an unseen area.
Each tile image is converted with :func:`pipelines.synth.convert_dubai` (water kept), given random
building heights (walls) and vehicles, and seen from random nadir poses (uniform position, yaw,
altitude in a range), exactly as :func:`pipelines.synth.write_uav_dataset` does for synthetic cities.

Output: ``out_dir/{train,val}/images/NNNNNN.png`` (RGB), ``masks/NNNNNN.png`` (UAV_CLASSES ids, 255 =
outside the tile or unlabeled), ``classes.yaml`` and ``index.csv`` (tile, part, pose). A finished split
is marked by ``index.csv``; an interrupted one is rendered again (same seed, same files).

:func:`write_dubai_sat_split` gathers the tiles' own images and masks (no rendering) into one split
folder for the demo's U-Net, which segments the tile 8 satellite image into the demo's map.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml

from localize.formats import Camera, atomic_write_text, frame_name, write_png
from localize.taxonomy import IGNORE, UAV_CLASSES

DUBAI_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dubai-mbrsc"


def dubai_pairs(root: str | Path, tiles: Sequence[int]) -> list[tuple[Path, Path, str]]:
    """(image, mask, name) for every part of the given tiles; FileNotFoundError naming what is missing."""
    root = Path(root)
    out = []
    for t in tiles:
        d = root / f"tile{t}"
        imgs = sorted((d / "images").glob("*.jpg"))
        if not imgs:
            raise FileNotFoundError(f"{d / 'images'}: no Dubai images (expected image_part_00N.jpg; set the Dubai root)")
        for img in imgs:
            mask = d / "masks" / (img.stem + ".png")
            if not mask.is_file():
                raise FileNotFoundError(f"{mask}: mask missing for {img}")
            out.append((img, mask, f"tile{t}/{img.stem}"))
    return out


def write_dubai_uav_split(out_dir: str | Path, pairs: Sequence[tuple[Path, Path, str]], n_frames: int, seed: int,
                          camera: Camera, altitude: tuple[float, float] = (150.0, 250.0),
                          heights: tuple[int, int] = (4, 12), progress: bool = True) -> Path:
    """Render ``n_frames`` UAV frames + masks from random poses over the given Dubai parts.

    Parts are drawn with probability proportional to their area. Poses keep the footprint's centre
    inside the part (edges outside the part are ignore = 255 in the mask, black in the image).

    Returns
    -------
    Path of ``out_dir`` (with images/, masks/, classes.yaml, index.csv)
    """
    from tqdm import tqdm

    from pipelines.synth import Renderer, building_heights, convert_dubai, place_vehicles

    out = Path(out_dir)
    # what the split was rendered from: a finished split of other parts (e.g. tile 8's), frames, seed, camera
    # or ranges is rendered again, not reused
    recipe = {"parts": [name for _, _, name in pairs], "n_frames": int(n_frames), "seed": int(seed),
              "camera": [camera.width, camera.height, camera.hfov_deg], "altitude": list(map(float, altitude)),
              "heights": list(map(int, heights))}
    if (out / "index.csv").is_file():
        try:
            if json.loads((out / "split.json").read_text(encoding="utf-8")) == recipe:
                return out
        except (OSError, ValueError):
            pass
    # another recipe's frames, or an interrupted write's (no index.csv yet): training reads every file in
    # images/, so none of them may stay beside this write's
    for sub in ("images", "masks"):
        shutil.rmtree(out / sub, ignore_errors=True)
    (out / "index.csv").unlink(missing_ok=True)
    rng = np.random.default_rng(seed)
    worlds = []
    for img, mask, name in pairs:
        smap, rgb = convert_dubai(img, mask, 1.0, water="keep")
        h = building_heights(smap, rng, heights[0], heights[1])
        veh = place_vehicles(smap, rng)
        worlds.append((name, smap, rgb, h, veh))
    area = np.array([w[1].labels.size for w in worlds], float)
    choice = rng.choice(len(worlds), size=n_frames, p=area / area.sum())
    renderers: dict[int, object] = {}
    rows = []
    for k in tqdm(range(n_frames), desc=f"render {out.name}", unit="frame", disable=not progress):
        i = int(choice[k])
        name, smap, rgb, h, veh = worlds[i]
        if i not in renderers:
            renderers[i] = Renderer(smap, camera, h, rgb, veh)
        Wm, Hm = smap.extent_m
        alt = float(rng.uniform(*altitude))
        x, y = float(rng.uniform(0.1 * Wm, 0.9 * Wm)), float(rng.uniform(0.1 * Hm, 0.9 * Hm))
        yaw = float(rng.uniform(-np.pi, np.pi))
        lab, im = renderers[i].render((x, y, alt, yaw), with_rgb=True, rng=rng)
        write_png(out / "images" / frame_name(k), im)
        write_png(out / "masks" / frame_name(k), lab)
        rows.append([frame_name(k), name, f"{x:.2f}", f"{y:.2f}", f"{alt:.2f}", f"{yaw:.5f}"])
    atomic_write_text(out / "classes.yaml", yaml.safe_dump({"classes": list(UAV_CLASSES), "ignore_index": IGNORE}, sort_keys=False))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["file", "part", "x", "y", "alt", "yaw"])
    w.writerows(rows)
    atomic_write_text(out / "split.json", json.dumps(recipe) + "\n")
    atomic_write_text(out / "index.csv", buf.getvalue())  # written last: marks the split as complete
    return out


def write_dubai_sat_split(out_dir: str | Path, pairs: Sequence[tuple[Path, Path, str]]) -> Path:
    """A satellite training split of the given Dubai parts: ``out_dir/images/<tile>_<part>.jpg`` and
    ``masks/<tile>_<part>.png`` (the dataset's RGB masks), linked to the originals (copied where links
    are impossible), for the demo's U-Net, so that tiles and held-out parts are chosen by list.

    The split is built in a temporary folder and renamed into place, marked complete by ``index.csv``;
    a complete one of the same parts whose files all resolve is kept as it is (other parts, or broken
    links after the dataset moved, rebuild it).
    """
    import os
    import shutil
    import tempfile

    out = Path(out_dir)
    if (out / "index.csv").is_file():
        rows = list(csv.DictReader(io.StringIO((out / "index.csv").read_text(encoding="utf-8"))))
        if [r["part"] for r in rows] == [name for _, _, name in pairs] and all(
                (out / "images" / (r["stem"] + Path(r["image"]).suffix)).exists()
                and (out / "masks" / (r["stem"] + Path(r["mask"]).suffix)).exists() for r in rows):
            return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        rows = []
        for sub in ("images", "masks"):
            (tmp / sub).mkdir()
        for img, mask, name in pairs:
            stem = name.replace("/", "_")
            for src, dst in ((img, tmp / "images" / (stem + img.suffix)), (mask, tmp / "masks" / (stem + mask.suffix))):
                try:
                    os.symlink(Path(src).resolve(), dst)
                except OSError:
                    shutil.copy2(src, dst)
            rows.append([stem, name, str(img), str(mask)])
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["stem", "part", "image", "mask"])
        w.writerows(rows)
        (tmp / "index.csv").write_text(buf.getvalue(), encoding="utf-8")
        if out.exists():  # an incomplete earlier attempt
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
