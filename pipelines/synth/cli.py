"""Generate synthetic worlds, flights and training sets; convert Dubai tiles.

  swapf synth city    --size 2000x1500 --seed 0 --out runs/city
  swapf synth flight  --map city --size 2000x1500 --frames 200 --seed 0 --out runs/city_flight
  swapf synth flight  --map dubai --frames 200 --out runs/dubai_flight
  swapf synth dataset uav --n 200 --seed 0 --out runs/uav_train
  swapf synth dataset sat --n 64 --seed 0 --out runs/sat_train
  swapf synth dubai   --out runs/dubai_map
  swapf synth contact --flight runs/city_flight

Sizes are WIDTHxHEIGHT in pixels. Everything is seeded: the same command gives the same files.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from pathlib import Path

import numpy as np

from localize.argtypes import between, int_at_least, nonneg_float, nonneg_int, out_path, positive_float, positive_int

DEFAULT_HELP = " (default: %(default)s)"


def _size(text: str) -> tuple[int, int]:
    """'2000x1500' -> (width, height)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 2000x1500") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"size {text!r}: expected positive pixels")
    return w, h


def _whole_range(text: str) -> tuple[float, float]:
    """'4-12' -> (4, 12): building heights in whole metres (the heights PNG is uint8 metres)."""
    lo, hi = _range(text)
    if lo != int(lo) or hi != int(hi) or hi > 255:
        raise argparse.ArgumentTypeError(f"{text!r}: expected whole metres LO-HI within 0..255, e.g. 4-12")
    return lo, hi


def _range(text: str, low: str = "0 <= LO") -> tuple[float, float]:
    """'200' -> (200, 200); '150-500' -> (150, 500). ``low``: the lower bound the error states."""
    try:
        parts = [float(v) for v in text.split("-")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number or LO-HI, e.g. 200 or 150-500") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or not 0 <= parts[0] <= parts[1]:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number or LO-HI with {low} <= HI")
    return parts[0], parts[1]


def _shown(value) -> str:
    """An option's value as the user wrote it (a size as WIDTHxHEIGHT, a range as LO-HI)."""
    if isinstance(value, tuple):
        sep = "x" if all(isinstance(v, int) for v in value) else "-"
        return sep.join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return str(value)


def _altitude(text: str) -> tuple[float, float]:
    """'200' or '150-500' (m above ground), both > 0."""
    lo, hi = _range(text, low="0 < LO")
    if lo <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an altitude > 0 m, or LO-HI with 0 < LO <= HI")
    return lo, hi


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="synth_command", metavar="{city,flight,dataset,dubai,contact}", required=True)

    p = sub.add_parser("city", help="a procedural city: map.png/.yaml, heights.png, map_rgb.png, preview, vehicles.csv",
                       description="Write a procedural city: map.png + map.yaml (WORLD_CLASSES), heights.png (building "
                                   "heights in whole metres), map_rgb.png (top-down RGB), map_preview.png (colourized), "
                                   "vehicles.csv (x,y,heading,length,width in m).")
    p.add_argument("--size", type=_size, default="2000x1500", help="map size WIDTHxHEIGHT in pixels" + DEFAULT_HELP)
    p.add_argument("--mpp", type=positive_float, default=1.0, help="metres per pixel" + DEFAULT_HELP)
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed" + DEFAULT_HELP)
    p.add_argument("--no-rgb", action="store_true", help="skip the RGB image")
    p.add_argument("--out", type=out_path, required=True, help="output folder")

    p = sub.add_parser("flight", help="a rendered flight folder (labels, rgb, video, telemetry, gt, camera, map)",
                       description="Write a flight folder: labels/NNNNNN.png, rgb/NNNNNN.png, video.mp4, telemetry.csv "
                                   "(row k = motion from frame k to k+1), gt.csv, camera.yaml, map.png + map.yaml, "
                                   "map_rgb.png, flight.yaml and contact_sheet.png.")
    p.add_argument("--map", default="city",
                   help="'city' (a procedural city), 'dubai' (the vendored Dubai tile 8 part 3 and its RGB) or the path "
                        "of a map PNG with its YAML sidecar" + DEFAULT_HELP)
    p.add_argument("--size", type=_size, default=None,
                   help="city size WIDTHxHEIGHT in pixels (--map city only; default 2000x1500)")
    p.add_argument("--mpp", type=positive_float, default=None,
                   help="metres per pixel of the city or of the Dubai tile (not with --map PATH: its sidecar says; "
                        "default 1.0)")
    p.add_argument("--heights", type=Path, default=None, help="building heights PNG (uint8 m) for a --map PATH")
    p.add_argument("--rgb-map", type=Path, default=None, help="RGB image aligned with a --map PATH, for RGB frames")
    p.add_argument("--dubai-heights", type=_whole_range, default=None,
                   help="random building heights LO-HI (m) for maps without heights (dubai, a PATH without "
                        "--heights); 0 = flat roofs (default 4-12)")
    p.add_argument("--frames", type=int_at_least(2, "a flight has at least one step"),
                   default=200, help="number of frames, at least 2" + DEFAULT_HELP)
    p.add_argument("--fps", type=positive_float, default=1.0, help="frame rate (Hz)" + DEFAULT_HELP)
    p.add_argument("--speed", type=nonneg_float, default=12.0, help="ground speed (m/s)" + DEFAULT_HELP)
    p.add_argument("--altitude", type=_altitude, default="200",
                   help="fixed altitude (m), or LO-HI for a smooth variable profile, e.g. 150-500" + DEFAULT_HELP)
    p.add_argument("--yaw-mode", choices=["track", "fixed", "free"], default="track",
                   help="yaw along the track, constant, or the track plus a varying crab angle" + DEFAULT_HELP)
    p.add_argument("--width", type=positive_int, default=512, help="frame width (px)" + DEFAULT_HELP)
    p.add_argument("--height", type=positive_int, default=512, help="frame height (px)" + DEFAULT_HELP)
    p.add_argument("--hfov", type=between(0.0, 180.0), default=60.0, help="horizontal field of view (deg)" + DEFAULT_HELP)
    p.add_argument("--telemetry-noise", choices=["none", "low", "medium", "high"], default="medium",
                   help="telemetry noise preset (white noise, biases, scale error; see TelemetryNoise)" + DEFAULT_HELP)
    p.add_argument("--seg-noise", choices=["none", "light", "medium", "strong"], default="none",
                   help="segmentation noise on the label frames (confusion, boundaries, dropped/spurious blobs)" + DEFAULT_HELP)
    p.add_argument("--map-change", type=between(0.0, 1.0, closed=True), default=0.0,
                   help="fraction of buildings removed/added in the written map.png (an outdated map)" + DEFAULT_HELP)
    p.add_argument("--compass", action="store_true", help="add a noisy compass 'yaw' column to telemetry.csv")
    p.add_argument("--no-alt", action="store_true", help="leave the 'alt' column out of telemetry.csv (altitude unknown)")
    p.add_argument("--no-rgb", action="store_true", help="skip rgb/ frames (the video then shows the labels)")
    p.add_argument("--no-video", action="store_true", help="skip video.mp4")
    p.add_argument("--no-contact", action="store_true", help="skip contact_sheet.png")
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress bar")
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed: the world, the track, the rendering noise and "
                   "the map change each draw from their own stream spawned from it (numpy SeedSequence(seed).spawn(4))"
                   + DEFAULT_HELP)
    p.add_argument("--out", type=out_path, required=True, help="output folder")

    p = sub.add_parser("dataset", help="a training set for seg/: satellite tiles or UAV frames with masks",
                       description="Write images/NNNNNN.png (RGB), masks/NNNNNN.png (class ids, 255 = ignore), "
                                   "classes.yaml and index.csv. 'sat': tiles of synthetic cities' RGB and maps "
                                   "(SAT_CLASSES, water -> 255 unless --water keep). 'uav': frames rendered from random "
                                   "poses (UAV_CLASSES).")
    p.add_argument("kind", choices=["uav", "sat"], help="which dataset")
    p.add_argument("--n", type=positive_int, default=100, help="number of samples" + DEFAULT_HELP)
    p.add_argument("--size", type=_size, default="512x512", help="frame / tile size WIDTHxHEIGHT (sat: square)" + DEFAULT_HELP)
    p.add_argument("--city-size", type=_size, default="1500x1500", help="size of each city WIDTHxHEIGHT" + DEFAULT_HELP)
    p.add_argument("--per-city", type=positive_int, default=50, help="samples per city before a new city is built" + DEFAULT_HELP)
    # defaults applied in _dataset, so that an option the other kind would ignore is refused
    p.add_argument("--altitude", type=_altitude, default=None, help="uav: altitude range LO-HI (m) (default: 120-400)")
    p.add_argument("--hfov", type=between(0.0, 180.0), default=None, help="uav: horizontal field of view (deg) (default: 60)")
    p.add_argument("--water", choices=["ignore", "keep"], default=None, help="sat: water as 255 or as class 4 (default: ignore)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed" + DEFAULT_HELP)
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", type=out_path, required=True, help="output folder")

    p = sub.add_parser("dubai", help="convert a Dubai tile (RGB image + colour mask) to map.png/.yaml + map_rgb.png",
                       description="Convert a Dubai MBRSC tile to our map format (WORLD_CLASSES; unlabeled -> 255). "
                                   "Defaults to the vendored tile 8 part 3 in data/dubai/.")
    p.add_argument("--image", type=Path, default=None, help="RGB image, with --mask (default: data/dubai/tile8_part3.jpg)")
    p.add_argument("--mask", type=Path, default=None, help="its RGB colour mask, with --image (default: data/dubai/tile8_part3_mask.png)")
    p.add_argument("--mpp", type=positive_float, default=1.0, help="metres per pixel" + DEFAULT_HELP)
    p.add_argument("--water", choices=["keep", "ignore"], default="keep", help="water as the class 'water' or as 255" + DEFAULT_HELP)
    p.add_argument("--out", type=out_path, required=True, help="output folder (writes map.png, map.yaml, map_rgb.png)")

    p = sub.add_parser("contact", help="a contact sheet PNG of a flight folder",
                       description="Map with the ground-truth track and footprints, plus RGB and label frames side by side.")
    p.add_argument("--flight", type=Path, required=True, help="flight folder written by 'swapf synth flight'")
    p.add_argument("--frames", type=positive_int, default=4, help="number of frames shown" + DEFAULT_HELP)
    p.add_argument("--out", type=out_path, default=None, help="output PNG (default: FLIGHT/contact_sheet.png)")


def main(args: argparse.Namespace) -> int:
    if args.synth_command != "contact":  # an output folder (contact's --out is a PNG)
        from localize.formats import check_writable

        check_writable(args.out)  # a file in the way, a read-only folder: one clear error before any work
    return {"city": _city, "flight": _flight, "dataset": _dataset, "dubai": _dubai, "contact": _contact}[args.synth_command](args)


def _city(args) -> int:
    from localize.formats import atomic_write_text, write_map, write_png
    from localize.taxonomy import colorize
    from pipelines.synth.city import make_city

    t0 = time.perf_counter()
    w, h = args.size
    city = make_city(h, w, args.mpp, seed=args.seed, rgb=not args.no_rgb)
    out = args.out
    write_map(out / "map.png", city.map, extra={"source": f"swapf synth city --seed {args.seed}"})
    write_png(out / "heights.png", city.heights)
    write_png(out / "map_preview.png", colorize(city.map.labels, city.map.classes))
    if city.rgb is not None:
        write_png(out / "map_rgb.png", city.rgb)
    else:  # an earlier city's RGB map must not stand beside this map
        (out / "map_rgb.png").unlink(missing_ok=True)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["x", "y", "heading", "length", "width"])
    wr.writerows([[f"{v:.3f}" for v in row] for row in city.vehicles])
    atomic_write_text(out / "vehicles.csv", buf.getvalue())
    print(f"city {w}x{h} px, {city.n_buildings} buildings, {len(city.vehicles)} vehicles -> {out} "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


def _read_heights(path: Path, shape) -> np.ndarray:
    from localize.formats import FormatError, read_label_png

    h = read_label_png(path, what="heights", values="building-height (whole metres)")
    if h.shape != shape:
        raise FormatError(f"{path}: heights are {h.shape[1]}x{h.shape[0]} px, expected the map's {shape[1]}x{shape[0]}")
    return h


def _flight(args) -> int:
    from localize.formats import Camera, FormatError, narrow_fov_warning, read_image_rgb, read_map
    from pipelines.synth.city import make_city
    from pipelines.synth.contact import contact_sheet_from_flight
    from pipelines.synth.dubai import building_heights, load_dubai_tile8
    from pipelines.synth.flight import make_flight
    from pipelines.synth.noise import change_map
    from pipelines.synth.vehicles import place_vehicles
    from pipelines.synth.writer import write_flight

    t0 = time.perf_counter()
    ss = np.random.SeedSequence(args.seed)
    s_world, s_flight, s_render, s_change = ss.spawn(4)
    r_world = np.random.default_rng(s_world)
    # an option the chosen map would ignore is refused, with what that map does instead
    kind = args.map if args.map in ("city", "dubai") else "path"
    checks = (  # option, value, the maps it applies to, what each other map does instead
        ("--heights", args.heights, ("path",), {"city": "makes its own heights", "dubai": "draws random heights "
                                                 "(--dubai-heights)"}),
        ("--rgb-map", args.rgb_map, ("path",), {"city": "renders its own RGB", "dubai": "brings its own RGB"}),
        ("--size", args.size, ("city",), {"dubai": "has its own size", "path": "has the map's size"}),
        ("--mpp", args.mpp, ("city", "dubai"), {"path": "takes its metres per pixel from its sidecar"}),
        ("--dubai-heights", args.dubai_heights, ("dubai", "path"), {"city": "makes its own heights"}),
    )
    for opt, value, applies, instead in checks:
        if value is not None and kind not in applies:
            which = " or ".join({"path": "a --map PATH", "city": "--map city", "dubai": "--map dubai"}[a] for a in applies)
            raise FormatError(f"{opt} {_shown(value)}: applies to {which} only (--map {args.map} {instead[kind]})")
    if args.heights is not None and args.dubai_heights is not None:
        raise FormatError(f"--dubai-heights {_shown(args.dubai_heights)}: random heights for a map without them; "
                          f"--heights {args.heights} gives this one's")
    mpp = 1.0 if args.mpp is None else args.mpp
    rand_heights = args.dubai_heights or (4.0, 12.0)
    map_extra = None  # map.yaml's source and attribution, for a map that carries them
    if args.map == "city":
        w, h = args.size or (2000, 1500)
        city = make_city(h, w, mpp, seed=int(s_world.generate_state(1)[0]), rgb=not args.no_rgb)
        smap, heights, rgb, vehicles = city.map, city.heights, city.rgb, city.vehicles
        source = f"city {w}x{h}"
    else:
        if args.map == "dubai":
            smap, rgb = load_dubai_tile8(mpp)
            heights = None
            source = "dubai tile 8 part 3"
            from pipelines.synth.dubai import ATTRIBUTION, TILE8_IMAGE, TILE8_MASK

            map_extra = {"source": f"{TILE8_IMAGE.name} + {TILE8_MASK.name}", "attribution": ATTRIBUTION}
        else:
            if not Path(args.map).is_file():
                what = "is a folder" if Path(args.map).is_dir() else "not found"
                raise FormatError(f"--map {args.map}: {what}; expected 'city' (a synthetic city), 'dubai' (the "
                                  "vendored Dubai tile) or the path of a semantic map PNG with its .yaml sidecar "
                                  "(e.g. FLIGHT/map.png)")
            smap = read_map(args.map)
            from localize.taxonomy import UAV_CLASSES
            from pipelines.synth.render import WORLD_TO_UAV, world_to_uav_lut

            lut = world_to_uav_lut(smap.classes)
            unknown = [c for i, c in enumerate(smap.classes) if lut[i] == 255]
            if unknown:
                known = sorted(set(WORLD_TO_UAV) | set(UAV_CLASSES))
                print(f"warning: --map {args.map}: class(es) {unknown} are none of the names the renderer knows "
                      f"({', '.join(known)}): their pixels render as unknown (255) in the label frames", file=sys.stderr)
            if not args.rgb_map and not args.no_rgb:
                print(f"note: --map {args.map} without --rgb-map: no RGB frames (no rgb/ or map_rgb.png; video.mp4 "
                      "shows the labels)", file=sys.stderr)
            rgb = read_image_rgb(args.rgb_map) if args.rgb_map else None
            if rgb is not None and rgb.shape[:2] != smap.labels.shape:
                raise FormatError(f"--rgb-map {args.rgb_map}: {rgb.shape[1]}x{rgb.shape[0]} px, expected the map's size "
                                  f"{smap.labels.shape[1]}x{smap.labels.shape[0]} ({args.map})")
            heights = _read_heights(args.heights, smap.labels.shape) if args.heights else None
            source = str(args.map)
        if heights is None and rand_heights[1] > 0:
            heights = building_heights(smap, r_world, int(rand_heights[0]), int(rand_heights[1]))
        vehicles = place_vehicles(smap, r_world)
        if args.no_rgb:
            rgb = None
    narrow = narrow_fov_warning(args.hfov, "--hfov")
    if narrow:
        print(f"warning: {narrow}", file=sys.stderr)
    cam = Camera(args.width, args.height, args.hfov)
    lo, hi = args.altitude
    alt = lo if lo == hi else (lo, hi)
    gt, tel = make_flight(smap, args.frames, seed=int(s_flight.generate_state(1)[0]), altitude=alt, fps=args.fps,
                          speed=args.speed, yaw_mode=args.yaw_mode, camera=cam, telemetry_noise=args.telemetry_noise,
                          with_alt=not args.no_alt, with_compass=args.compass)
    loc_map, change = smap, None
    if args.map_change > 0:
        loc_map, change = change_map(smap, np.random.default_rng(s_change), args.map_change)
    meta = {"command": "swapf synth flight", "map": source, "seed": args.seed, "altitude": list(args.altitude),
            "yaw_mode": args.yaw_mode, "telemetry_noise": args.telemetry_noise, "seg_noise_preset": args.seg_noise,
            "map_change": change}
    write_flight(args.out, smap, cam, gt, tel, heights=heights, rgb_map=rgb, vehicles=vehicles,
                 seg_noise=None if args.seg_noise == "none" else args.seg_noise, rng=np.random.default_rng(s_render),
                 localizer_map=loc_map, rgb_frames=rgb is not None, video=not args.no_video, meta=meta,
                 map_extra=map_extra, progress=not args.quiet)
    if not args.no_contact:
        contact_sheet_from_flight(args.out, args.out / "contact_sheet.png")
    print(f"flight of {args.frames} frames over {source} -> {args.out} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _dataset(args) -> int:
    from pipelines.synth.datasets import write_sat_dataset, write_uav_dataset

    t0 = time.perf_counter()
    cw, ch = args.city_size
    other = "uav" if args.kind == "sat" else "sat"
    for opt, value, kind in (("--altitude", args.altitude, "uav"), ("--hfov", args.hfov, "uav"), ("--water", args.water, "sat")):
        if value is not None and args.kind != kind:
            raise ValueError(f"{opt} {_shown(value)}: applies to 'dataset {other}' only, not to 'dataset {args.kind}'"
                             + (" (its frames keep water as the UAV class 'water')" if opt == "--water" else
                                " (tiles are top-down images of the map, not camera frames)"))
    altitude = args.altitude if args.altitude is not None else _altitude("120-400")
    hfov = 60.0 if args.hfov is None else args.hfov
    water = args.water or "ignore"
    if args.kind == "sat":
        if args.size[0] != args.size[1]:
            raise ValueError(f"--size {args.size[0]}x{args.size[1]}: satellite tiles are square, expected WIDTH = HEIGHT")
        if min(cw, ch) < args.size[0]:
            raise ValueError(f"--city-size {cw}x{ch}: smaller than a tile (--size {args.size[0]}x{args.size[1]}); "
                             "expected a city at least as big as its tiles")
        write_sat_dataset(args.out, args.n, args.seed, tile=args.size[0], city_size=(ch, cw), water=water,
                          tiles_per_city=args.per_city, progress=not args.quiet)
    else:
        from localize.formats import narrow_fov_warning

        narrow = narrow_fov_warning(hfov, "--hfov")
        if narrow:
            print(f"warning: {narrow}", file=sys.stderr)
        write_uav_dataset(args.out, args.n, args.seed, size=(args.size[1], args.size[0]), city_size=(ch, cw),
                          hfov_deg=hfov, altitude=altitude, frames_per_city=args.per_city, progress=not args.quiet)
    print(f"{args.kind} dataset of {args.n} samples -> {args.out} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _dubai(args) -> int:
    from pipelines.synth.dubai import vendored_tile8, write_dubai

    if (args.image is None) != (args.mask is None):
        # one of the pair alone would be paired with the vendored tile's other half
        raise ValueError(f"--image and --mask: got only --{'image' if args.mask is None else 'mask'}, expected both "
                         "(an image and its colour mask) or neither (the vendored Dubai tile 8 part)")
    if args.image is None:
        image, mask = vendored_tile8()
    else:
        image, mask = args.image, args.mask
    smap, _ = write_dubai(args.out / "map.png", image, mask, args.mpp, args.water)
    print(f"{image} + {mask} -> {args.out}/map.png ({smap.labels.shape[1]}x{smap.labels.shape[0]} px, {args.mpp:g} m/px)")
    return 0


def _contact(args) -> int:
    from localize.formats import FormatError
    from pipelines.synth.contact import contact_sheet_from_flight

    if args.out is not None and args.out.suffix.lower() != ".png":
        raise ValueError(f"--out {args.out}: expected a .png file (the contact sheet is written as PNG)")
    if not Path(args.flight).is_dir():
        raise FormatError(f"--flight {args.flight}: {'is a file' if Path(args.flight).exists() else 'not found'}; "
                          "expected a flight folder written by 'swapf synth flight'")
    p = contact_sheet_from_flight(args.flight, args.out, n=args.frames)
    print(f"contact sheet -> {p}")
    return 0
