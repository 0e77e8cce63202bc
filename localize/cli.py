"""Localize a UAV flight on a semantic satellite map with SWA-PF.

Reads the label frames (LABELS/000000.png ...), telemetry.csv, camera.yaml and the semantic map
(MAP.png + MAP.yaml), runs the semantic-weighted particle filter and writes poses.csv, poses.tum,
diagnostics.csv, config.yaml and trajectory.png to --out; with --gt also metrics.json and
error.png; poses.geojson (WGS84 lon/lat) when the map's sidecar is georeferenced. Formats and conventions
in full: the README's "File formats and conventions".

conventions, in short:
  x, y     metres from the map's top-left corner: x to the right (columns), y down (rows)
  yaw      radians, 0 when the image's up points to the map's up, positive clockwise on the map
           (not ROS REP 103's counter-clockwise; poses.tum converts: rotation about z by pi/2 - yaw)
  telemetry.csv  frame,t,vx,vy,yaw_rate[,alt][,yaw]: t in s, strictly increasing; vx forward and vy
           right in m/s (body frame); yaw_rate in rad/s (clockwise positive); alt in m above ground;
           yaw a compass heading in rad, used only with use_compass: true. Row k carries the motion
           from frame k to frame k+1 (over t[k+1] - t[k])
  camera.yaml    width, height (px of the label frames), hfov_deg (degrees); nadir pinhole

example:
  swapf localize --map runs/f/map.png --labels runs/f/labels --telemetry runs/f/telemetry.csv \\
      --camera runs/f/camera.yaml --gt runs/f/gt.csv --seed 0 --out runs/f/loc
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from localize.argtypes import nonneg_int, numbers, out_path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", required=True, help="semantic map: NAME.png with its NAME.yaml sidecar, or a GeoTIFF")
    p.add_argument("--labels", required=True, help="folder of UAV label frames 000000.png, 000001.png, ...")
    p.add_argument("--telemetry", required=True, help="telemetry.csv: frame,t,vx,vy,yaw_rate[,alt][,yaw]")
    p.add_argument("--camera", required=True, help="camera.yaml: width, height, hfov_deg of the label frames")
    p.add_argument("--config", default=None, help="localizer YAML config (default: built-in defaults, see configs/localize/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config key, e.g. --set filter.n_particles=40000 (repeatable)")
    p.add_argument("--confusion", default=None, metavar="CONFUSION.csv",
                   help="the UAV segmenter's validation confusion matrix (a seg checkpoint's confusion.csv): each map "
                        "class's samples weigh by how often its predictions are right, so unreliable labels need more "
                        "frames to confirm a pose (= --set observation.confusion=PATH)")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--start", type=numbers(2, 3, "X,Y or X,Y,YAW_DEG (map metres, degrees)"), metavar="X,Y[,YAW]",
                       help="where the flight starts, e.g. the last GNSS fix: map metres (x right, y down from the top-left "
                            "corner) and optionally the heading (degrees clockwise from the map's up: on a rotated or "
                            "UTM map, subtract the grid's angle from a true-north heading). Until the first "
                            "confirmation, most of the particles drawn and the look-alikes the estimate must beat are "
                            "where this start, carried along by the odometry, puts the vehicle; the rest search the "
                            "whole map. A start far outside --start-sigma can mislead the first confirmation. It "
                            "replaces the --config file's start position (init.start_xy_m or init.start_lonlat) and, "
                            "with YAW, its init.start_yaw_deg; the file's other start keys (the sigmas) stay")
    start.add_argument("--start-lonlat", type=numbers(2, 3, "LON,LAT or LON,LAT,YAW_DEG (WGS84 degrees)"),
                       metavar="LON,LAT[,YAW]", help="the same in WGS84 longitude and latitude (a georeferenced map; pyproj), "
                       "e.g. --start-lonlat -122.42,37.77 (west and south negative)")
    p.add_argument("--start-sigma", type=numbers(1, 2, "M or M,DEG (positive numbers)"), metavar="M[,DEG]",
                   help="the start's standard deviation in metres, and of its heading in degrees (default 30 m, 15 deg)")
    p.add_argument("--gt", default=None, help="ground truth gt.csv (frame,x,y,alt,yaw): adds metrics.json and error.png")
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed: the same seed gives the same trajectory")
    p.add_argument("--out", required=True, type=out_path, help="output folder")
    p.add_argument("--no-plots", action="store_true", help="skip trajectory.png and error.png")
    p.add_argument("--quiet", "--no-progress", dest="quiet", action="store_true", help="no progress bar")


def _apply_start(cfg, args: argparse.Namespace) -> None:
    """--start / --start-lonlat / --start-sigma into the config's init section (over the config file's)."""
    from localize.schema import ConfigError

    given = args.start if args.start is not None else args.start_lonlat
    if given is None and args.start_sigma is None:
        return
    ic = cfg.init
    if given is not None:
        ic.start_xy_m, ic.start_lonlat = (given[:2], None) if args.start is not None else (None, given[:2])
        if len(given) == 3:
            ic.start_yaw_deg = given[2]
    if args.start_sigma is not None:
        ic.start_sigma_m = args.start_sigma[0]
        if len(args.start_sigma) == 2:
            ic.start_sigma_yaw_deg = args.start_sigma[1]
    if not (ic.start_xy_m is not None or ic.start_lonlat is not None or ic.start_yaw_deg is not None):
        raise ConfigError("--start-sigma: given without a start, expected --start or --start-lonlat too (or a start "
                          "in the --config file's init section)")
    try:
        cfg.validate()
    except ConfigError as e:
        raise ConfigError(f"--start / --start-lonlat / --start-sigma: {e}") from None


def main(args: argparse.Namespace) -> int:
    from localize.schema import load_config
    from localize.swapf.config import LocalizeConfig
    from localize.swapf.files import localize_from_files

    from localize.formats import narrow_fov_warning, read_camera

    cfg = load_config(LocalizeConfig, args.config, args.overrides)
    narrow = narrow_fov_warning(read_camera(args.camera).hfov_deg, str(args.camera))  # (swapf run has its own)
    if narrow:
        print(f"warning: {narrow}", file=sys.stderr)
    from localize.schema import ConfigError
    from localize.swapf.observation import read_confusion
    from localize.taxonomy import MappingError

    where = (args.config or "the built-in defaults") + (f" (with --set {' '.join(args.overrides)})" if args.overrides else "")
    if args.confusion:
        from localize.formats import not_a_file

        if not Path(args.confusion).is_file():
            raise not_a_file(Path(args.confusion), "--confusion: confusion matrix CSV")
        read_confusion(args.confusion)  # its format, before any work
        cfg.observation.confusion = args.confusion
        cfg.validate()
    elif cfg.observation.confusion:  # the config file's: its format before any work, naming the file
        try:
            read_confusion(cfg.observation.confusion)
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None
    _apply_start(cfg, args)
    try:
        summary = localize_from_files(args.map, args.labels, args.telemetry, args.camera, args.out, cfg, gt_path=args.gt,
                                      seed=args.seed, progress=not args.quiet, plots=not args.no_plots)
    except MappingError as e:  # the config's mapping (UAV class -> map class) against the map or the labels
        raise MappingError(f"{where}: {e}") from None
    keys = ["frames", "converged_fraction", "convergence_frame", "rmse_m", "median_m", "recall10", "recall10_all",
            "yaw_rmse_deg", "alt_mae_m", "label_fit_median", "frames_withheld", "median_step_ms"]
    print(json.dumps({k: summary[k] for k in keys if k in summary}, indent=2))
    print(f"outputs in {args.out}")
    return 0
