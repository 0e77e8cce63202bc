"""The end-to-end demo on a real map (what ``make demo`` runs).

1. If the demo's segmenters are missing, train them on the real Dubai tiles 1-7 only (never tile 8;
   progress bars; an interrupted training resumes from its last Lightning checkpoint):
   the UAV segmenter ``checkpoints/segformer_b0_dubai-uav7-256_demo/`` (SegFormer-B0, on frames rendered
   over those tiles into ``out/demo/uav-dubai/``; ``configs/seg/segformer_b0_dubai-uav7-256_demo.yaml``)
   and the satellite segmenter ``checkpoints/unet_vgg16_dubai-sat4_demo/`` (the VGG16 U-Net, on their
   satellite images, ``out/demo/sat-dubai/``; ``configs/seg/unet_vgg16_dubai-sat4_demo.yaml``).
2. Render the demo flight over the vendored Dubai tile 8 part 3 RGB image: a fixed seed (``--seed``,
   default 0, never tuned to the result), 256 x 256 px, 60 deg FOV, 200 m, 1 frame/s at 12 m/s,
   medium telemetry noise, random building heights (walls) and vehicles -> ``runs/demo/flight/``
   (video.mp4, telemetry.csv, gt.csv, camera.yaml, map.png + map.yaml, the true labels/).
3. ``swapf run --config configs/pipeline/demo_dubai_tile8.yaml``: segment the tile 8 satellite image
   into the semantic map (the U-Net), segment the video (SegFormer-B0), localize with SWA-PF on that
   map, write poses, plots and ``runs/demo/run/report.md`` (with the map's and the labels' accuracy
   against the dataset's own annotation).
4. Print the metrics table and the paths of the plots, beside the same localizer's result on the
   flight's true label frames (``reference_true_labels``: what a perfect UAV segmenter would give).

A later run reuses the checkpoint, the flight and every up-to-date stage; ``--force`` redoes the
pipeline stages, ``--retrain`` the segmenters.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[1]
SEG_CONFIG = ROOT / "configs" / "seg" / "segformer_b0_dubai-uav7-256_demo.yaml"
MAP_CONFIG = ROOT / "configs" / "seg" / "unet_vgg16_dubai-sat4_demo.yaml"
PIPE_CONFIG = ROOT / "configs" / "pipeline" / "demo_dubai_tile8.yaml"
TRAIN_TILES = (1, 2, 3, 4, 5, 6, 7)
HELD_OUT_PART = "image_part_009"  # of each training tile: the validation frames
CAMERA = (256, 256, 60.0)
ALTITUDE = 200.0


def _train_if_missing(config: Path, prepare, what: str, retrain: bool, progress: bool, log,
                      check=None) -> tuple[Path, float]:
    """Train ``config``'s run unless its weights are there; ``prepare(cfg)`` writes its data first;
    ``check()`` (the training data is there and laid out right) runs before an old run is deleted."""
    from seg import load_seg_config, train
    from seg.training import config_changes

    cfg = load_seg_config(str(config))
    run_dir = cfg.run_dir
    changed = config_changes(cfg, run_dir / "config.yaml") if (run_dir / "config.yaml").is_file() else []
    if changed and not retrain:  # the demo owns these runs: trained under other settings, they are redone
        log(f"[demo] {run_dir} was trained under other settings than {config} ({'; '.join(changed[:3])}"
            f"{' ...' if len(changed) > 3 else ''}): training it again")
        retrain = True
    if (run_dir / "model.safetensors").is_file() and not retrain:
        return run_dir, 0.0
    t0 = time.perf_counter()
    if check is not None:
        check()  # a missing or misplaced dataset must not cost the working checkpoint first
    if retrain and run_dir.exists():
        shutil.rmtree(run_dir)
    prepare(cfg)
    resume = (run_dir / "lightning" / "last.ckpt").is_file()
    log(f"[demo] training the {what} {cfg.run} ({'resuming' if resume else 'from scratch'}; capped at "
        f"{cfg.trainer.max_time}) -> {run_dir}")
    metrics = train(cfg, resume=resume, progress=progress)
    val = metrics.get("val") or {}
    if val:
        log(f"[demo] {what}: val mIoU {val.get('mIoU', float('nan')):.3f}, pixel accuracy "
            f"{val.get('pixel_accuracy', float('nan')):.3f} on held-out parts of tiles 1-7")
    if metrics.get("stopped_early"):
        log(f"[demo] note: this machine is slower (or busier) than the one the demo was sized for: the 15-minute budget's cap "
            f"stopped the {what} {metrics['stopped_early']}, so the demo's results differ from "
            "the recorded ones (benchmarks/results/pipeline_demo.md)")
    return run_dir, time.perf_counter() - t0


def _split_parts(dubai_root) -> tuple[list, list]:
    """(train, val) Dubai parts: every part of tiles 1-7 but the held-out ones, and those."""
    from pipelines.demo_data import DUBAI_ROOT, dubai_pairs

    pairs = dubai_pairs(dubai_root or DUBAI_ROOT, TRAIN_TILES)
    return ([p for p in pairs if not p[2].endswith(HELD_OUT_PART)], [p for p in pairs if p[2].endswith(HELD_OUT_PART)])


def ensure_checkpoint(seg_config: Path = SEG_CONFIG, dubai_root=None, n_train: int = 2400, n_val: int = 48,
                      retrain: bool = False, progress: bool = True, log=print) -> tuple[Path, float]:
    """The demo's UAV segmenter (SegFormer-B0), trained first when missing (on frames rendered over
    tiles 1-7); returns (folder, seconds spent)."""
    from localize.formats import Camera

    from pipelines.demo_data import write_dubai_uav_split

    def prepare(cfg):
        tr, va = _split_parts(dubai_root)
        cam = Camera(*CAMERA)
        root = cfg.data.resolve_root()
        log(f"[demo] rendering {n_train} + {n_val} training frames over Dubai tiles {TRAIN_TILES[0]}-{TRAIN_TILES[-1]} "
            f"-> {root}")
        write_dubai_uav_split(root / cfg.data.train[0], tr, n_train, seed=1, camera=cam, altitude=(150.0, 250.0), progress=progress)
        write_dubai_uav_split(root / cfg.data.val[0], va, n_val, seed=2, camera=cam, altitude=(150.0, 250.0), progress=progress)

    return _train_if_missing(seg_config, prepare, "UAV segmenter", retrain, progress, log,
                             check=lambda: _split_parts(dubai_root))


def ensure_map_checkpoint(map_config: Path = MAP_CONFIG, dubai_root=None, retrain: bool = False, progress: bool = True,
                          log=print) -> tuple[Path, float]:
    """The demo's satellite segmenter (the VGG16 U-Net that makes the tile 8 map), trained first when
    missing (on the satellite images of tiles 1-7); returns (folder, seconds spent)."""
    from pipelines.demo_data import write_dubai_sat_split

    def prepare(cfg):
        tr, va = _split_parts(dubai_root)
        root = cfg.data.resolve_root()
        log(f"[demo] satellite training parts of Dubai tiles {TRAIN_TILES[0]}-{TRAIN_TILES[-1]} -> {root}")
        write_dubai_sat_split(root / cfg.data.train[0], tr)
        write_dubai_sat_split(root / cfg.data.val[0], va)

    return _train_if_missing(map_config, prepare, "satellite segmenter", retrain, progress, log,
                             check=lambda: _split_parts(dubai_root))


def ensure_flight(out: Path, n_frames: int = 150, seed: int = 0, progress: bool = True, log=print) -> Path:
    """Render the demo flight over Dubai tile 8 into ``out`` unless it is there with the same settings."""
    import numpy as np

    from localize.formats import Camera
    from localize.schema import safe_load
    from pipelines.synth import building_heights, load_dubai_tile8, make_flight, place_vehicles, write_flight

    from pipelines.stages import source_hash

    # and the code that renders it: a renderer fix must not keep scoring the flight the old code made
    want = {"demo_seed": seed, "demo_frames": n_frames, "camera": list(CAMERA), "altitude": ALTITUDE,
            "telemetry_noise": "medium", "render_code": source_hash("pipelines.synth", "localize.camera")}
    info = out / "flight.yaml"
    if info.is_file():
        old = safe_load(info.read_text(encoding="utf-8")) or {}
        if all(old.get(k) == v for k, v in want.items()):
            return out
    log(f"[demo] rendering the demo flight ({n_frames} frames, seed {seed}) over Dubai tile 8 -> {out}")
    world, rgb = load_dubai_tile8()
    ss = np.random.SeedSequence(seed)
    s_world, s_flight, s_render = ss.spawn(3)
    r_world = np.random.default_rng(s_world)
    heights = building_heights(world, r_world)
    vehicles = place_vehicles(world, r_world)
    cam = Camera(*CAMERA)
    gt, tel = make_flight(world, n_frames, seed=int(s_flight.generate_state(1)[0]), altitude=ALTITUDE, camera=cam,
                          telemetry_noise="medium")
    meta = dict(want, command="swapf demo", map="dubai tile 8 part 3 (vendored)")
    write_flight(out, world, cam, gt, tel, heights=heights, rgb_map=rgb, vehicles=vehicles,
                 rng=np.random.default_rng(s_render), rgb_frames=False, video=True, meta=meta, progress=progress)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    from localize.argtypes import int_at_least, nonneg_int

    # checked here: a bad value found after the first run's training would waste its minutes
    p.add_argument("--frames", type=int_at_least(2, "a flight"), default=150,
                   help="frames of the demo flight (default 150, 1 frame/s)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the demo flight (default 0)")
    p.add_argument("--force", action="store_true", help="redo the pipeline stages even when up to date")
    p.add_argument("--retrain", action="store_true", help="train the demo segmenters (UAV and satellite) again")
    p.add_argument("--dubai-root", type=Path, default=None,
                   help="the Dubai aerial-imagery set (folders tile1 ... tile7, each with images/ and masks/) that a "
                        "first run trains the segmenters on; default ../shared/data/dubai-mbrsc beside the project")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="pipeline config overrides, e.g. segment.backend=torch")
    p.add_argument("--set", dest="set_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="the same as a positional override (the spelling of swapf localize); repeatable")


#: the demo's Recall@10m target (issue: "Recall@10m at least 95 % on the demo flight"), after convergence
RECALL_TARGET = 0.95


def demo_verdict(loc: dict, ref: dict, seg: Optional[dict]) -> Optional[str]:
    """A plain-words reading of a demo result that missed its target (None when it met it): whether the
    localizer reported no pose or converged on wrong places, and what the same localizer on the true
    label frames (``ref``) says about where the gap comes from. ``loc`` and ``ref`` hold
    :func:`localize.metrics.compute_metrics` keys; ``seg`` the flight labels' scores, if any."""
    labels = f" (its labels {seg['pixel_accuracy']:.1%} right)" if seg and seg.get("pixel_accuracy") is not None else ""
    gap, recall = "", loc.get("recall10")
    if ref.get("recall10") is not None:
        gap = (f" On the flight's true label frames the same localizer, map, telemetry and seed give Recall@10m "
               f"{ref['recall10']:.1%} from frame {ref['convergence_frame']}"
               + (", no better: the map (or the flight) is what limits it." if recall is not None and ref["recall10"] <= recall
                  else f": the gap is the UAV segmenter's{labels}." if ref["recall10"] >= RECALL_TARGET
                  # a first run's capped satellite segmenter can make a map on which even true labels miss
                  else f", under the target too: the map (or the flight) limits it, and the UAV segmenter{labels} "
                       "costs the rest."))
    elif ref:
        gap = " On the flight's true label frames it does not converge either: the map (or the flight) is what limits it."
    why = (" The demo segmenters train for a few CPU minutes from scratch, and their labels vary from one "
           "training run to the next (README, 'The demo').")
    if loc.get("convergence_frame") is None:
        return ("the localizer never declared convergence on the demo segmenter's labels: its poses are all flagged "
                "not converged, rather than a confident wrong one." + gap + why)
    if recall is None or recall >= RECALL_TARGET:
        return None
    wrong = loc.get("converged_wrong_fraction") or 0.0
    return (f"the demo missed its Recall@10m target ({RECALL_TARGET:.0%}): {recall:.1%} from frame "
            f"{loc['convergence_frame']} on" + (f", and {wrong:.0%} of its converged frames are more than 50 m off "
                                               "(a confident wrong pose)" if wrong > 0 else "") + "." + gap + why)


#: pipeline config keys that hold paths (a command-line override of one is read from the user's folder)
PATH_KEYS = tuple(f"inputs.{k}" for k in ("video", "telemetry", "camera", "gt", "map", "satellite", "gt_labels", "gt_map")) + (
    "out_dir", "segment.checkpoint", "map_segment.checkpoint", "localize.observation.confusion")


def user_paths_absolute(overrides: list[str], cwd: Path) -> list[str]:
    """``overrides`` with each relative path value of a :data:`PATH_KEYS` key made absolute against ``cwd``
    (the demo then works in the project root; ``null`` and absolute paths are kept)."""
    import json

    from localize.schema import parse_override

    out = []
    for o in overrides:
        key = o.partition("=")[0].strip()
        if key in PATH_KEYS:
            value = parse_override(o)[1]  # as the config reads it: quotes removed, null as None
            if isinstance(value, str) and value and not Path(value).is_absolute():
                o = f"{key}={json.dumps(str(cwd / value))}"  # quoted: a path with '#' or ': ' stays one string
        out.append(o)
    return out


def main(args: argparse.Namespace) -> int:
    from pipelines.config import load_pipeline_config
    from pipelines.run import print_summary, run_pipeline

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    here = Path.cwd()
    # what the user typed is relative to where they typed it; the demo config's own paths to the project root
    overrides = user_paths_absolute([*args.overrides, *getattr(args, "set_overrides", [])], here)
    root = getattr(args, "dubai_root", None)
    if root is not None:
        root = here / root
    if not PIPE_CONFIG.is_file():  # a built package: working there would write runs/ into site-packages
        raise FileNotFoundError(
            f"{PIPE_CONFIG} not found: the demo runs in a source checkout of swapf (its configs/, data/ and "
            f"checkpoints/ folders), and {ROOT} is an installed package without them. Run `make demo` in a "
            "clone of the repository, or install the clone with `pip install -e .`")
    if here.resolve() != ROOT:
        print(f"[demo] working in {ROOT} (the demo's paths are relative to the project root)")
        os.chdir(ROOT)
    t0 = time.perf_counter()
    load0 = list(os.getloadavg())
    progress = not args.no_progress
    cfg = load_pipeline_config(str(PIPE_CONFIG), overrides)
    from seg import load_seg_config

    def demos(used, config):  # the pipeline reads the demo's own segmenter (not one given by an override)
        return Path(used).resolve() == load_seg_config(str(config)).run_dir.resolve()

    ckpt, seg_s = None, 0.0
    if demos(cfg.segment.checkpoint, SEG_CONFIG):
        ckpt, seg_s = ensure_checkpoint(dubai_root=root, retrain=args.retrain, progress=progress)
    map_ckpt, map_s = None, 0.0
    # a ready map given by an override needs no satellite segmenter, another checkpoint no training
    if cfg.inputs.satellite is not None and demos(cfg.map_segment.checkpoint, MAP_CONFIG):
        map_ckpt, map_s = ensure_map_checkpoint(dubai_root=root, retrain=args.retrain, progress=progress)
    train_s = seg_s + map_s
    for used, trained in ((cfg.segment.checkpoint, ckpt), (cfg.map_segment.checkpoint, map_ckpt)):
        if trained is not None and Path(used).resolve() != trained.resolve():
            print(f"[demo] note: the pipeline config uses {used}, the demo trained {trained}")
    t1 = time.perf_counter()
    own = Path(load_pipeline_config(str(PIPE_CONFIG)).inputs.video).parent  # the demo's own flight folder
    if Path(cfg.inputs.video).parent.resolve() == own.resolve():
        ensure_flight(own, args.frames, args.seed, progress)
    else:  # a flight of the user's (inputs.video overridden): used as it is, never rendered over
        print(f"[demo] inputs.video {cfg.inputs.video}: not the demo's own flight ({own}); it is used as it is")
    flight_s = time.perf_counter() - t1
    result = run_pipeline(cfg, str(PIPE_CONFIG.relative_to(ROOT)) if PIPE_CONFIG.is_relative_to(ROOT) else str(PIPE_CONFIG),
                          force=args.force, progress=progress)
    print()
    print_summary(result, cfg)
    seg = result.get("segmentation")
    if seg:
        print(f"segmentation on the demo flight: pixel accuracy {seg['pixel_accuracy']:.1%}, mIoU {seg['mIoU']:.3f}")
    mq = result.get("map_quality")
    if mq:
        print(f"the U-Net's tile 8 map against the dataset's mask: pixel accuracy {mq['pixel_accuracy']:.1%}, "
              f"mIoU {mq['mIoU']:.3f}")
    ref = result.get("reference_true_labels") or {}
    verdict = demo_verdict(result["localize"], ref, seg)
    if verdict:
        print(verdict)
    total = time.perf_counter() - t0
    print(f"demo: {total:.1f} s in all (training {train_s:.1f} s, flight {flight_s:.1f} s, pipeline "
          f"{result['total_seconds']:.1f} s)")
    timing = {"total_seconds": round(total, 1), "trained": train_s > 0, "train_seconds": round(train_s, 1),
              "train_seconds_uav_segmenter": round(seg_s, 1), "train_seconds_map_segmenter": round(map_s, 1),
              "flight_seconds": round(flight_s, 1), "pipeline_seconds": round(result["total_seconds"], 1),
              "stages": result["stages"], "load_average_start": load0, "load_average_end": list(os.getloadavg()),
              "cpus": os.cpu_count(), "metrics": {k: result["localize"].get(k) for k in
                                                  ("frames", "recall10", "recall10_all", "rmse_m", "median_m",
                                                   "convergence_frame", "converged_fraction", "yaw_rmse_deg",
                                                   "ellipse95_coverage")},
              "segmentation": seg, "map_quality": mq,
              "reference_true_labels": {k: ref.get(k) for k in ("recall10", "recall10_all", "rmse_m", "convergence_frame",
                                                                "converged_fraction", "ellipse95_coverage")}
              if ref else None}
    from localize.formats import atomic_write_text

    atomic_write_text(Path(cfg.out_dir) / "demo_timing.json", json.dumps(timing, indent=2, default=str) + "\n")
    return 0
