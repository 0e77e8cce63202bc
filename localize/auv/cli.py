"""swapf auv-sim: Monte Carlo comparison of the object-level semantic PF and the geometric PF (AUV).

A seeded 50 x 50 m arena of man-made structures (pipes, pillars, boxes, tanks, wrecks) is built around
a planned lawnmower trajectory (or read from --catalog). In every run the vehicle follows the path with noisy odometry and two
particle filters (the same core filter, motion model, particles and random streams) localize it: one
from object detections (class, range, bearing; after Maurelli et al. 2019), one from a ray-cast range
scan of the same structures. Writes to OUT/:

  summary.json   per variant: mean error over time, mean / median final error, time per run, speed ratio
  runs.csv       one row per (variant, run): final and mean error, final yaw error, final particle variance,
                 converged at the end (0/1: a compact estimate that passes the fit test), compact at the end
                 (0/1: the estimator's claim alone), the fit test's z, the truth inside the final 95 %
                 ellipse (0/1), the filter's time and the fit test's
  error.png      mean position error over time with a +-1 std band, both variants
  variance.png   mean particle variance (x, y trace) over time
  arena.png      the structures, their classes and the trajectory
  catalog.csv    the arena's object catalog (class,x,y,heading,length,width)
  config.yaml    the resolved configuration

Example:  swapf auv-sim --runs 100 --particles 500 --seed 0 --out runs/auv/
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import warnings
from pathlib import Path

import numpy as np

from localize.argtypes import nonneg_int, out_path, positive_int
from localize.formats import atomic_write_text, make_out_dir, remove_made_dir, write_staged
from localize.schema import dump_config, load_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="YAML config (see configs/auv/default.yaml); defaults when omitted")
    p.add_argument("--runs", type=positive_int, default=None, help="Monte Carlo runs per variant (config default: 100)")
    p.add_argument("--particles", type=positive_int, default=None, help="particles of both filters (config default: 500)")
    p.add_argument("--seed", type=nonneg_int, default=None, help="seed of the arena and of every run (config default: 0)")
    p.add_argument("--catalog", default=None, metavar="CATALOG.csv",
                   help="the arena's objects from this catalog (class,x,y,heading,length,width, as auv-sim writes it) "
                        "instead of a generated arena; they must lie inside arena.size_x x size_y and off the planned "
                        "path (= --set catalog=PATH)")
    p.add_argument("--variants", nargs="+", choices=["semantic", "geometric"], default=None,
                   help="which filters to run (default: both)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set scanner.n_beams=72 (repeatable)")
    p.add_argument("--out", required=True, type=out_path, help="output folder (created)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def resolve_config(args: argparse.Namespace):
    from localize.auv.sim import AuvSimConfig

    ov = list(args.overrides)
    if args.runs is not None:
        ov.append(f"runs={args.runs}")
    if args.particles is not None:
        ov.append(f"filter.n_particles={args.particles}")
    if args.seed is not None:
        ov.append(f"seed={args.seed}")
    if args.variants is not None:
        ov.append(f"variants=[{','.join(args.variants)}]")
    cfg = load_config(AuvSimConfig, args.config, ov)
    if args.catalog is not None:  # a path as given (an override would read it as YAML: 'null', '[a].csv')
        import dataclasses

        cfg = dataclasses.replace(cfg, catalog=str(args.catalog))
    return cfg


def json_safe(v):
    """``v`` with every non-finite float as None (JSON null): strict JSON, which other tools read."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    return v


def write_runs_csv(path: Path, result) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["variant", "run", "final_error_m", "mean_error_m", "final_yaw_error_deg", "final_variance_m2",
                "final_converged", "final_compact", "fit_z", "truth_in_ellipse", "time_s", "fit_time_s"])
    for v, rs in result.runs.items():
        for r in rs:
            w.writerow([v, r.run, repr(r.final_error), repr(float(r.error.mean())), repr(math.degrees(float(r.yaw_error[-1]))),
                        repr(float(r.variance[-1])), int(r.final_converged), int(bool(r.converged[-1])),
                        "" if math.isnan(r.fit_z) else repr(float(r.fit_z)), int(r.truth_in_ellipse), repr(r.time_s),
                        repr(r.fit_time_s)])
    atomic_write_text(path, buf.getvalue())


def _save(fig, path: Path) -> None:
    from localize.formats import atomic_write_bytes

    b = io.BytesIO()
    fig.savefig(b, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, b.getvalue())


COLORS = {"semantic": "tab:blue", "geometric": "tab:orange"}


def plot_series(path: Path, summary: dict, dt: float, key: str, ylabel: str, band_key: str | None = None, log: bool = False,
                title: str = "") -> None:
    from matplotlib.figure import Figure  # not pyplot: a notebook's backend and figures are left alone

    fig = Figure(figsize=(7, 3.6))
    ax = fig.subplots()
    for v, d in summary["variants"].items():
        m = np.asarray(d[key])
        t = dt * np.arange(1, m.size + 1)
        ax.plot(t, m, color=COLORS.get(v), label=v)
        if band_key is not None:
            s = np.asarray(d[band_key])
            ax.fill_between(t, np.maximum(m - s, 0), m + s, color=COLORS.get(v), alpha=0.2)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"{summary['n_runs']} runs per variant{title}")
    _save(fig, path)


def plot_arena(path: Path, world) -> None:
    from matplotlib import colormaps
    from matplotlib.figure import Figure  # not pyplot: a notebook's backend and figures are left alone
    from matplotlib.patches import Circle

    from localize.auv.world import CLASSES

    cat = world.catalog
    prims = cat.primitives()
    cmap = colormaps["tab10"]
    fig = Figure(figsize=(6, 6))
    ax = fig.subplots()
    for (cx, cy, r), k in zip(prims.circles, prims.circle_obj):
        ax.add_patch(Circle((cx, cy), r, fill=False, color=cmap(int(cat.cls[k])), lw=1.5))
    for (x0, y0, x1, y1), k in zip(prims.segments, prims.segment_obj):
        ax.plot([x0, x1], [y0, y1], color=cmap(int(cat.cls[k])), lw=1.5)
    for i, c in enumerate(CLASSES):
        ax.plot([], [], color=cmap(i), label=c)
    p = world.trajectory.poses
    ax.plot(p[:, 0], p[:, 1], "k--", lw=1, label="trajectory")
    ax.plot(p[0, 0], p[0, 1], "^", color="black", mfc="white", ms=7, mew=1.5, label="start")  # not a class colour
    ax.set_xlim(0, world.size[0])
    ax.set_ylim(world.size[1], 0)  # y down
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"AUV arena: {len(cat.cls)} objects, the planned trajectory")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)  # beside the arena: it hid objects
    _save(fig, path)


def _run_and_write(cfg, args: argparse.Namespace, world, out: Path) -> dict:
    """The Monte Carlo runs of :func:`main`, then every output into ``out`` (through a scratch folder: an
    interrupted or failed run leaves a previous run's outputs as they were, never a folder mixing two runs)."""
    from localize.auv.sim import run_monte_carlo
    from localize.auv.world import write_catalog

    total = cfg.runs * len(cfg.variants)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="auv-sim runs", unit="run")
    try:
        result = run_monte_carlo(cfg, progress=(bar.update if bar is not None else None), world=world)
    finally:
        if bar is not None:
            bar.close()
    summary = result.summary()
    summary["seed"] = cfg.seed
    summary["n_particles"] = cfg.filter.n_particles
    summary["n_beams"] = cfg.scanner.n_beams

    def write(d: Path) -> None:
        dump_config(cfg, d / "config.yaml")
        write_catalog(d / "catalog.csv", world.catalog)
        write_runs_csv(d / "runs.csv", result)
        dt = world.trajectory.dt
        about = f", {cfg.filter.n_particles} particles, seed {cfg.seed}"
        plot_series(d / "error.png", summary, dt, "error_over_time_mean_m", "position error (m), mean +- std",
                    "error_over_time_std_m", title=about)
        plot_series(d / "variance.png", summary, dt, "variance_over_time_mean_m2", "particle variance x+y (m^2)",
                    log=True, title=about)
        plot_arena(d / "arena.png", world)
        atomic_write_text(d / "summary.json", json.dumps(json_safe(summary), indent=1, allow_nan=False))

    write_staged(out, write)
    return summary


def main(args: argparse.Namespace) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    from localize.auv.sim import build_world, model_mismatch

    cfg = resolve_config(args)
    out = Path(args.out)
    world = build_world(cfg)
    for w in model_mismatch(cfg):
        warnings.warn(w, stacklevel=1)
    created = make_out_dir(out)  # before the runs: a folder that cannot be made is an error now
    try:
        summary = _run_and_write(cfg, args, world, out)
    except BaseException:
        remove_made_dir(created)
        raise
    for v, d in summary["variants"].items():
        print(f"{v:9s}  final error {d['mean_final_error_m']:.3f} m (median {d['median_final_error_m']:.3f})  "
              f"mean error {d['mean_error_m']:.3f} m  time/run {d['mean_time_per_run_s']:.3f} s")
    if "speed_ratio_semantic_over_geometric" in summary:
        r = summary["speed_ratio_semantic_over_geometric"]
        print(f"semantic is {r:.1f}x faster than geometric" if r >= 1 else f"semantic is {1 / r:.1f}x slower than geometric")
    print(f"wrote {out}/summary.json, runs.csv, error.png, variance.png, arena.png, catalog.csv, config.yaml")
    return 0
