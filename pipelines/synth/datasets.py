"""Training sets for ``seg/`` from synthetic cities (stable API: the seg trainer calls these).

Both writers produce ``out_dir/images/NNNNNN.png`` (RGB), ``out_dir/masks/NNNNNN.png`` (uint8 class
index PNGs, 255 = ignore) and ``out_dir/classes.yaml`` (``classes``: names, index = mask value;
``ignore_index: 255``), plus ``index.csv`` saying where each sample came from. Each city is seeded
from ``numpy.random.SeedSequence(seed)``, so the same seed gives the same files.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import yaml

from localize.formats import Camera, atomic_write_text, frame_name, write_png, write_staged
from localize.taxonomy import IGNORE, SAT_CLASSES, UAV_CLASSES, WORLD_CLASSES
from pipelines.synth.city import make_city
from pipelines.synth.flight import footprint_radius
from pipelines.synth.render import Renderer


def _write_dataset(out: Path, write) -> None:
    """``write(scratch)`` writes images/, masks/, classes.yaml and index.csv into a scratch folder, moved into
    ``out`` when it ends (each folder replacing the earlier one whole). A write that fails half-way (a
    frame below a tall building, a city too small, a full disk, Ctrl-C) leaves the earlier dataset as it
    was: training reads every file in images/, so a half-written one beside an earlier index.csv, or an
    earlier, larger write's extra frames, would be trained on."""
    out.mkdir(parents=True, exist_ok=True)
    write_staged(out, write, stale=("images", "masks", "classes.yaml", "index.csv"), markers=("classes.yaml", "index.csv"))


def _write_index(out: Path, header: list[str], rows: list[list]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    atomic_write_text(out / "index.csv", buf.getvalue())


def write_sat_dataset(out_dir, n_tiles: int, seed: int, tile: int = 512, city_size: tuple[int, int] = (2048, 2048),
                      mpp: float = 1.0, water: str = "ignore", tiles_per_city: int = 16, progress: bool = True) -> Path:
    """Satellite tiles + masks cut at random from synthetic cities' RGB images and maps.

    Parameters
    ----------
    out_dir : output folder
    n_tiles : number of tiles
    seed : dataset seed
    tile : tile side (px)
    city_size : (height, width) of each city (px); must be >= tile
    mpp : m/px of the cities
    water : 'ignore' -> water is 255 in the masks (SAT_CLASSES, the paper's four); 'keep' -> masks in
        WORLD_CLASSES (water = 4)
    tiles_per_city : tiles cut from each city before a new one is built

    Returns
    -------
    Path of ``out_dir``
    """
    from tqdm import tqdm

    if water not in ("ignore", "keep"):
        raise ValueError(f"water={water!r}, expected 'ignore' or 'keep'")
    H, W = city_size
    if H < tile or W < tile:
        raise ValueError(f"city_size {city_size} is smaller than the tile ({tile} px)")
    out = Path(out_dir)
    classes = SAT_CLASSES if water == "ignore" else WORLD_CLASSES
    lut = np.arange(256, dtype=np.uint8)
    if water == "ignore":
        lut[WORLD_CLASSES.index("water")] = IGNORE
    seeds = np.random.SeedSequence(seed)

    def write(stage: Path) -> None:
        rows, city, rng = [], None, None
        for k in tqdm(range(n_tiles), desc="sat tiles", unit="tile", disable=not progress):
            if k % tiles_per_city == 0:
                child = seeds.spawn(1)[0]
                city_seed = int(child.generate_state(1)[0])
                city = make_city(H, W, mpp, seed=city_seed)
                rng = np.random.default_rng(child)
            r0, c0 = int(rng.integers(0, H - tile + 1)), int(rng.integers(0, W - tile + 1))
            write_png(stage / "images" / frame_name(k), city.rgb[r0:r0 + tile, c0:c0 + tile])
            write_png(stage / "masks" / frame_name(k), lut[city.map.labels[r0:r0 + tile, c0:c0 + tile]])
            rows.append([frame_name(k), city_seed, r0, c0])
        atomic_write_text(stage / "classes.yaml", yaml.safe_dump({"classes": list(classes), "ignore_index": IGNORE},
                                                                 sort_keys=False))
        _write_index(stage, ["file", "city_seed", "row", "col"], rows)

    _write_dataset(out, write)
    return out


def write_uav_dataset(out_dir, n_frames: int, seed: int, size: tuple[int, int] = (512, 512),
                      city_size: tuple[int, int] = (1500, 1500), mpp: float = 1.0, hfov_deg: float = 60.0,
                      altitude: tuple[float, float] = (120.0, 400.0), frames_per_city: int = 50,
                      progress: bool = True) -> Path:
    """UAV RGB frames + UAV_CLASSES masks rendered from random poses over synthetic cities.

    Parameters
    ----------
    out_dir : output folder
    n_frames : number of frames
    seed : dataset seed
    size : (height, width) of the frames (px)
    city_size : (height, width) of each city (px)
    mpp : m/px of the cities
    hfov_deg : horizontal field of view of the camera
    altitude : (lo, hi) range of the uniformly drawn altitudes (m)
    frames_per_city : frames rendered per city before a new one is built (different cities make
        held-out evaluation possible: see index.csv's city_seed)

    Returns
    -------
    Path of ``out_dir``
    """
    from tqdm import tqdm

    cam = Camera(int(size[1]), int(size[0]), float(hfov_deg))
    lo, hi = (float(a) for a in altitude)
    out = Path(out_dir)
    seeds = np.random.SeedSequence(seed)

    def write(stage: Path) -> None:
        rows, renderer, rng = [], None, None
        for k in tqdm(range(n_frames), desc="uav frames", unit="frame", disable=not progress):
            if k % frames_per_city == 0:
                child = seeds.spawn(1)[0]
                city_seed = int(child.generate_state(1)[0])
                city = make_city(city_size[0], city_size[1], mpp, seed=city_seed)
                renderer = Renderer(city.map, cam, city.heights, city.rgb, city.vehicles)
                rng = np.random.default_rng(child)
                Wm, Hm = city.map.extent_m
            alt = float(rng.uniform(lo, hi))
            m = footprint_radius(cam, alt)
            if 2 * m >= min(Wm, Hm):
                need = int(np.ceil(2 * footprint_radius(cam, hi))) + 1
                raise ValueError(f"--city-size {city_size[1]}x{city_size[0]} px ({Wm:.0f}x{Hm:.0f} m at {mpp:g} m/px) is "
                                 f"too small for frames at {alt:.0f} m altitude (--altitude up to {hi:g} m, a {2 * m:.0f} m "
                                 f"footprint): expected a city of at least {need}x{need} m, or a lower --altitude")
            x, y = float(rng.uniform(m, Wm - m)), float(rng.uniform(m, Hm - m))
            yaw = float(rng.uniform(-np.pi, np.pi))
            lab, img = renderer.render((x, y, alt, yaw), with_rgb=True, rng=rng)
            write_png(stage / "images" / frame_name(k), img)
            write_png(stage / "masks" / frame_name(k), lab)
            rows.append([frame_name(k), city_seed, f"{x:.3f}", f"{y:.3f}", f"{alt:.3f}", f"{yaw:.6f}"])
        atomic_write_text(stage / "classes.yaml", yaml.safe_dump({"classes": list(UAV_CLASSES), "ignore_index": IGNORE},
                                                                 sort_keys=False))
        _write_index(stage, ["file", "city_seed", "x", "y", "alt", "yaw"], rows)

    _write_dataset(out, write)
    return out
