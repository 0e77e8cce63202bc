"""Localize a flight stored in the swapf file formats and write every output.

Outputs in ``out_dir``: ``poses.csv``, ``poses.tum``, ``diagnostics.csv``, ``config.yaml`` (the
resolved config), and with ground truth ``metrics.json``, ``error.png``; ``trajectory.png`` always.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import sys
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from localize.formats import (
    FormatError, atomic_write_text, check_frames_match, json_text, list_label_frames, make_out_dir, read_camera, read_gt,
    read_label_frame, read_map, read_telemetry, remove_made_dir, write_poses, write_staged, write_tum,
)
from localize.metrics import compute_metrics
from localize.schema import dump_config
from localize.swapf.config import LocalizeConfig
from localize.swapf.localizer import LocalizationResult, check_setup, localize_flight
from localize.taxonomy import IGNORE


def write_diagnostics(path, res: LocalizationResult) -> None:
    buf = io.StringIO()
    names = [f.name for f in dataclasses.fields(res.records[0])]
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for r in res.records:
        row = []
        for n in names:
            v = getattr(r, n)
            if isinstance(v, (bool, np.bool_)):
                v = int(v)
            elif isinstance(v, float):  # the time exactly (poses.csv's; Unix times need 16 digits), the rest to 6
                v = repr(v) if n == "t" else f"{v:.6g}"
            row.append(v)
        w.writerow(row)
    atomic_write_text(path, buf.getvalue())


def check_gt_frames(gt_path, gt, frames: np.ndarray, log=None) -> None:
    """Ground truth must share frames with the flight; a partial one is a warning (metrics on those)."""
    have = np.isin(frames, gt.frame)
    if not have.any():
        raise FormatError(f"{gt_path}: ground truth has frames {int(gt.frame.min())}-{int(gt.frame.max())}, none of the "
                          f"flight's {int(frames.min())}-{int(frames.max())}: expected the telemetry's frame indices")
    if not have.all() and log is not None:
        log(f"{gt_path}: ground truth for {int(have.sum())} of {frames.size} frames; "
            f"metrics are over those frames only")


def _skipped_by_segment_video(labels_dir, tel_frames: np.ndarray, frames: dict, uav_classes
                              ) -> tuple[set[int], Optional[int]]:
    """Telemetry frames that have no label frame because segment-video left them out on purpose (not a
    multiple of its ``--stride``) or could not decode them, as its ``segment.json`` records; empty when
    the folder has no such record (then every telemetry frame needs its label frame). Second: the last
    frame when the record says the video's decoding stopped there (truncated or damaged: the frames after
    it are missing), else None.

    The record's classes must be the config's ``uav_classes``: a satellite checkpoint's labels
    (building, ground, ...) would otherwise be read as roof, wall, ..."""
    meta = Path(labels_dir) / "segment.json"
    if not meta.is_file():
        return set(), None
    try:
        m = json.loads(meta.read_text(encoding="utf-8"))
        stride, damaged = int(m.get("stride", 1)), {int(f) for f in m.get("damaged", [])}
        last, classes = m.get("last_frame"), m.get("classes")
        last = None if last is None else int(last)
        stopped = last if m.get("missing_after") is not None else None
    except (ValueError, TypeError, AttributeError) as e:
        raise FormatError(f"{meta}: not a segment-video record ({e}); expected the JSON that segment-video writes") from None
    if classes is not None and list(classes) != list(uav_classes):
        raise FormatError(f"{meta}: the label frames were made by a checkpoint with classes {list(classes)}, expected "
                          f"the config's uav_classes {list(uav_classes)} (in that order): segment the video with a "
                          "UAV checkpoint, or set uav_classes and mapping for these classes")
    if stride < 1:
        raise FormatError(f"{meta}: field 'stride' is {stride}, expected a positive integer")
    return {int(f) for f in tel_frames.tolist() if int(f) not in frames
            and (last is None or int(f) <= last) and (int(f) % stride != 0 or int(f) in damaged)}, stopped


def _print_warning(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


def check_localize_inputs(map_path, smap, cam, tel, telemetry_path, cfg: LocalizeConfig,
                          warn: Callable[[str], None] = _print_warning) -> None:
    """Everything the localizer needs of its inputs that can be checked without running it (``swapf run``
    checks it before segmenting the video): the compass column, a map with labelled pixels, the config
    against the map (:func:`~localize.swapf.localizer.check_setup`). A map smaller than a frame's footprint
    is a warning (each frame then sees mostly off-map ground, and a 'converged' estimate means little)."""
    if cfg.use_compass and tel.yaw is None:
        raise FormatError(f"{telemetry_path}: config use_compass: true, but the telemetry has no yaw column "
                          "(the compass); add one or set use_compass: false")
    known = smap.labels != IGNORE
    if not known.any():
        raise FormatError(f"{map_path}: every pixel is 255 (unknown): no map class to localize on")
    check_setup(smap, cfg, str(map_path))
    alt = float(np.median(tel.alt)) if tel.alt is not None and cfg.use_telemetry_alt else cfg.motion.alt_min
    foot = 2.0 * alt * math.tan(math.radians(cam.hfov_deg) / 2.0)  # the frame's width on the ground
    h, w = smap.labels.shape
    size = min(h, w) * smap.meters_per_pixel  # the narrower side: a strip's frames see mostly off-map ground too
    if foot > size:
        warn(f"{map_path}: the map ({w * smap.meters_per_pixel:g} x {h * smap.meters_per_pixel:g} m) is "
             f"narrower than one frame's footprint ({foot:.0f} m wide at {alt:.0f} m altitude): the frames see "
             "mostly ground off the map")


def localize_from_files(
    map_path, labels_dir, telemetry_path, camera_path, out_dir, cfg: Optional[LocalizeConfig] = None,
    gt_path=None, seed: int = 0, progress: bool = True, plots: bool = True, config_name: str = "config.yaml",
    geojson: bool = True, plot_title: str = "SWA-PF", warn: Callable[[str], None] = _print_warning,
) -> dict:
    """Run SWA-PF on files; returns a summary dict (metrics when ground truth is given).

    ``config_name``: the resolved localizer config's file name in ``out_dir`` (``swapf run`` keeps
    ``config.yaml`` for its own config there). ``geojson``: also write ``poses.geojson`` (WGS84) when
    the map is georeferenced (``swapf run`` has a stage of its own for it). ``plot_title``: what the
    figures' titles call the run. ``warn``: where warnings about the inputs go (default: stderr).

    The outputs are made in a scratch folder inside ``out_dir`` and moved in when all are done: a run that
    fails (or is interrupted) leaves an earlier run's outputs whole, never a mix of the two."""
    cfg = cfg or LocalizeConfig()
    smap = read_map(map_path)
    cam = read_camera(camera_path)
    tel = read_telemetry(telemetry_path)
    check_localize_inputs(map_path, smap, cam, tel, telemetry_path, cfg, warn)
    frames = list_label_frames(labels_dir)
    skipped, stopped = _skipped_by_segment_video(labels_dir, tel.frame, frames, cfg.uav_classes)
    if stopped is not None and tel.frame.max() > stopped:
        # as swapf run does: the rows after the frame where the video's decoding stopped are not localized
        after = tel.frame > stopped
        warn(f"{telemetry_path}: {int(after.sum())} row(s) for frames {int(tel.frame[after][0])}.."
             f"{int(tel.frame[after][-1])} come after frame {stopped}, where the video's decoding stopped (truncated "
             f"or damaged video, per {Path(labels_dir) / 'segment.json'}); those frames are not localized")
        tel = tel.rows(~after)
    if skipped:
        print(f"note: {labels_dir}: {len(skipped)} telemetry frame(s) without a label frame that segment-video "
              f"skipped (--stride) or could not decode, per its segment.json: predict-only steps", file=sys.stderr)
    check_frames_match(tel, list(frames) + sorted(skipped), telemetry_path, labels_dir)
    gt = read_gt(gt_path) if gt_path is not None else None
    if gt is not None:
        check_gt_frames(gt_path, gt, tel.frame, log=warn)
    out = Path(out_dir)
    created = make_out_dir(out)  # now, not after the run; removed again if the run fails before writing into it
    try:
        return _run_and_write(smap, cam, tel, cfg, seed, progress, frames, skipped, camera_path, map_path, out, gt,
                              plots, config_name, geojson, plot_title, warn)
    except BaseException:
        remove_made_dir(created)
        raise


def _run_and_write(smap, cam, tel, cfg: LocalizeConfig, seed: int, progress: bool, frames: dict, skipped: set,
                   camera_path, map_path, out: Path, gt, plots: bool, config_name: str, geojson: bool, plot_title: str,
                   warn: Callable[[str], None]) -> dict:
    """The run of :func:`localize_from_files` on checked inputs, and its outputs moved into ``out``."""
    n_uav = len(cfg.uav_classes)

    def frame_iter():
        for f in tel.frame.tolist():
            if f in skipped:
                yield f, None  # a predict-only step
                continue
            lab = read_label_frame(frames[f], n_uav)
            if lab.shape != (cam.height, cam.width):
                raise FormatError(f"{frames[f]}: label frame is {lab.shape[1]}x{lab.shape[0]}, "
                                  f"expected {cam.width}x{cam.height} from {camera_path}")
            yield f, lab

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tel), desc="localize", unit="frame")
    try:
        res = localize_flight(smap, cam, frame_iter(), tel, cfg, seed, progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    # what this run did not write must not be left from an earlier one beside its poses (a rerun into the same
    # folder without --gt or plots); poses.geojson only when it is this function's to write
    return write_staged(out, lambda stage: _write_outputs(stage, res, cfg, smap, gt, map_path, seed, plots, config_name,
                                                          geojson, plot_title, warn),
                        stale=("metrics.json", "trajectory.png", "error.png") + (("poses.geojson",) if geojson else ()))


def _write_outputs(out: Path, res: LocalizationResult, cfg: LocalizeConfig, smap, gt, map_path, seed: int, plots: bool,
                   config_name: str, geojson: bool, plot_title: str, warn: Callable[[str], None]) -> dict:
    """Every output of :func:`localize_from_files` into the folder ``out``; returns the summary."""
    write_poses(out / "poses.csv", res.trajectory)
    write_tum(out / "poses.tum", res.trajectory)
    write_diagnostics(out / "diagnostics.csv", res)
    dump_config(cfg, out / config_name)
    wrote_geojson = False
    if geojson:
        from localize.geojson import is_georeferenced, write_geojson

        if is_georeferenced(smap):
            try:
                write_geojson(out / "poses.geojson", smap, res.trajectory, gt)
                wrote_geojson = True
            except ImportError:  # pyproj is in the 'geo' extra
                warn(f"{map_path} is georeferenced but pyproj is not installed: no poses.geojson "
                     "(pip install -e .[geo])")
    summary: dict = {
        "frames": len(res.trajectory),
        "converged_fraction": float(res.trajectory.converged.mean()),
        "fit_seconds": res.fit_seconds,
        "total_seconds": res.total_seconds,
        "median_step_ms": float(np.median([r.step_ms for r in res.records[1:]])) if len(res.records) > 1 else None,
        "seed": seed,
        "track_search": res.track_search,
    }
    if geojson:  # only where it is this function's to write (swapf run has a stage of its own)
        summary["geojson"] = wrote_geojson
    conv = np.flatnonzero(res.trajectory.converged)
    # the filter's own claim, known without ground truth (with it, the metrics below say the same frame)
    summary["convergence_frame"] = int(res.trajectory.frame[conv[0]]) if conv.size else None
    # converged once, but not at the end: the first frame of the last unconverged stretch
    summary["ends_unconverged_at"] = (int(res.trajectory.frame[conv[-1] + 1])
                                      if conv.size and conv[-1] + 1 < len(res.trajectory) else None)
    fits = np.array([r.label_fit for r in res.records], float)
    fits = fits[np.isfinite(fits)]
    # the labels' fit at the converged estimates (labelfit: kappa, 1 = all agree, 0 = chance), known without truth
    summary["label_fit_median"] = float(np.median(fits)) if fits.size else None
    withheld = {r.frame for r in res.records if r.label_fit_withheld}
    summary["frames_withheld"] = len(withheld)  # confirmed by the look-alike test, but the labels barely fit
    # ... and the flight ends so: its confirmation was not lost, the claim withheld (report.md says which; the
    # records start at the first label frame, the trajectory's rows at the telemetry's first)
    summary["ends_withheld"] = bool(summary["ends_unconverged_at"] is not None
                                    and all(int(f) in withheld for f in res.trajectory.frame[conv[-1] + 1:]))
    if res.class_reliability or any(a != 1.0 for a in res.class_coefficients.values()):
        summary["class_reliability"] = res.class_reliability
        summary["class_coefficients"] = res.class_coefficients
    if gt is not None:
        m = compute_metrics(res.trajectory, gt, res.covariances)
        # frames and converged_fraction stay the whole flight's; the metrics' own are over the frames with truth
        summary.update(m, frames=len(res.trajectory), gt_frames=m["frames"],
                       converged_fraction=summary["converged_fraction"], converged_fraction_gt_frames=m["converged_fraction"])
        atomic_write_text(out / "metrics.json", json_text(summary))  # NaN / inf as null: strict JSON
    if plots:
        from localize.plots import plot_errors, plot_trajectory

        plot_trajectory(out / "trajectory.png", smap, res.trajectory, gt, res.snapshots, title=f"{plot_title}: trajectory")
        if gt is not None:
            plot_errors(out / "error.png", res.trajectory, gt, title=f"{plot_title}: errors over time")
    return summary
