"""Benchmark 3 of issue 3: object-level semantic PF against the geometric (ray-cast) PF, AUV arena.

Both variants run in the same process, on the same arena, trajectory, odometry, initial particles
and filter seeds (``localize.auv.sim.run_monte_carlo``, alternating which variant goes first), with
the same particle count; the time per run is the filter's own time (predict, weight, resample,
estimate), the simulation of the sensors excluded. Targets (Maurelli et al. 2019): semantic at least
6x faster, mean final error at most the geometric one's and under 0.3 m.

    .venv/bin/python benchmarks/auv_semantic_vs_geometric.py [--runs 100] [--particles 500] [--seed 0]

writes benchmarks/results/auv_semantic_vs_geometric.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe, shown  # noqa: E402

from localize.argtypes import nonneg_int, out_path, positive_int  # noqa: E402
from localize.auv.sim import AuvSimConfig, run_monte_carlo  # noqa: E402
from localize.formats import atomic_write_text, check_out_dir  # noqa: E402
from localize.schema import ConfigError, apply_overrides, from_dict  # noqa: E402

SPEED_TARGET = 6.0
FINAL_ERROR_TARGET_M = 0.3
NOTES = """## Notes

- Fairness: both filters are the same core `ParticleFilter` with the same motion model, particle count,
  odometry, initial particles and random streams; both sensor models are numpy-vectorized over
  particles x observations x map elements and both keep only the map elements within sensor reach of
  the cloud's bounding box. The sensors' fields of view and ranges are in the header above: a scan
  gives {beams} ranges, the detector the objects below.{occlusion_line}
  {centre_line}
- Final error = error at the last step. Along the path, {visible_line}.
  A pose with no object in view is not a dead-reckoning step for either filter: the semantic one weighs
  the objects a particle expects to see and does not, and the scanner's beams can still reach structures.
"""


def _centre_line(world, cfg) -> str:
    """What the detector measures (range and bearing to an object's centre) against the scanner (the nearest
    surface along a beam): how far beyond the nearest point of its footprint an object's centre lies, over the
    sightings along the path. Disclosed: for extended objects the detector's fixes are idealized."""
    from localize.auv.detector import ObjectDetector

    det = ObjectDetector(world.catalog, cfg.detector)
    prims = world.catalog.primitives()
    gaps = []
    for p in world.trajectory.poses[1:]:
        for j in np.flatnonzero(det.visible(p)):
            d = [np.hypot(*(c[:2] - p[:2])) - c[2] for c, k in zip(prims.circles, prims.circle_obj) if k == j]
            for (x0, y0, x1, y1), k in zip(prims.segments, prims.segment_obj):
                if k == j:
                    a, b = np.array([x0, y0]), np.array([x1, y1])
                    t = np.clip(np.dot(p[:2] - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
                    d.append(np.hypot(*(a + t * (b - a) - p[:2])))
            if d:
                gaps.append(np.hypot(*(world.catalog.xy[j] - p[:2])) - max(min(d), 0.0))
    if not gaps:
        return "No object is in the detector's view along the path."
    g = np.asarray(gaps)
    return ("Not equal in another: the detector measures range and bearing to an object's centre (range noise "
            f"{cfg.detector.sigma_range:g} m), the scanner to the nearest surface along a beam. Over the {g.size} "
            f"sightings along the path the centre lies {g.mean():.2f} m (at most {g.max():.2f} m) beyond the "
            "nearest point of the object's footprint: for extended objects (pipes, wrecks) the semantic filter "
            "gets idealized centroid fixes.")


def _occlusion_line(world, cfg) -> str:
    """Whether the detector sees through structures (the ray-cast scanner never does): disclosed."""
    if cfg.detector.occlusion:
        return "\n  The detector's view is occluded by structures, as the scanner's beams are."
    from localize.auv.detector import ObjectDetector

    det = ObjectDetector(world.catalog, cfg.detector)
    occ = ObjectDetector(world.catalog, replace(cfg.detector, occlusion=True))
    poses = world.trajectory.poses[1:]
    hidden = sum(int(det.visible(p).sum() - occ.visible(p).sum()) for p in poses)
    at = sum(int(det.visible(p).sum() > occ.visible(p).sum()) for p in poses)
    return ("\n  Not equal in one respect: the detector (`detector.occlusion: false`) sees objects behind "
            f"structures, which the scanner cannot: {hidden} object sightings at {at} of {len(poses)} poses "
            "would be hidden with occlusion on.")


def _visible_line(world, cfg) -> str:
    """How many objects the detector has in view along the true path (measured, not assumed)."""
    from localize.auv.detector import ObjectDetector

    det = ObjectDetector(world.catalog, cfg.detector)
    n = np.array([int(det.visible(p).sum()) for p in world.trajectory.poses[1:]])  # the start is not observed
    return (f"the detector has {n.mean():.1f} objects in view per observed pose on average (before its "
            f"detection probability), none at {int((n == 0).sum())} of {n.size} poses")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=positive_int, default=100, help="Monte Carlo runs per variant")
    ap.add_argument("--particles", type=positive_int, default=500, help="particles of both filters")
    ap.add_argument("--seed", type=nonneg_int, default=0, help="seed of the arena and of every run")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the auv-sim config (configs/auv/default.yaml), repeatable")
    ap.add_argument("--out", type=out_path, default=ROOT / "benchmarks" / "results" / "auv_semantic_vs_geometric.md",
                    help="the Markdown record to write")
    args = ap.parse_args(argv)
    ov = [f"runs={args.runs}", f"filter.n_particles={args.particles}", f"seed={args.seed}"] + args.overrides
    try:  # bad input: one line, before the runs (not a traceback, nor after minutes of work)
        cfg = from_dict(AuvSimConfig, apply_overrides({}, ov), "<benchmark>")
        if args.out.is_dir():
            raise ValueError(f"{args.out}: --out is a folder, expected the Markdown file to write")
        check_out_dir(args.out.parent)
    except (ConfigError, ValueError) as e:
        ap.error(str(e))
    missing = {"semantic", "geometric"} - set(cfg.variants)
    if missing:  # before the runs, not after them
        raise SystemExit(f"--set variants: this benchmark compares both variants; {list(cfg.variants)} "
                         f"lacks {sorted(missing)}")
    from localize.auv.sim import model_mismatch

    for w in model_mismatch(cfg):
        print(f"warning: {w}", file=sys.stderr)
    from tqdm import tqdm

    t0 = time.perf_counter()
    with tqdm(total=cfg.runs * len(cfg.variants), desc="runs", unit="run") as bar:
        res = run_monte_carlo(cfg, progress=bar.update)
    wall = time.perf_counter() - t0
    s = res.summary()
    sem, geo = s["variants"]["semantic"], s["variants"]["geometric"]
    ratio = s["speed_ratio_semantic_over_geometric"]
    cmd = ".venv/bin/python benchmarks/auv_semantic_vs_geometric.py " + " ".join(
        [f"--runs {args.runs}", f"--particles {args.particles}", f"--seed {args.seed}"] + [f"--set {o}" for o in args.overrides])

    def row(name, d):
        return (f"| {name} | {d['mean_final_error_m']:.3f} | {d['median_final_error_m']:.3f} | {d['p90_final_error_m']:.3f} | "
                f"{d['mean_error_m']:.3f} | {d['mean_final_yaw_error_deg']:.2f} | {100 * d['final_converged_fraction']:.0f} % | "
                f"{100 * d['final_compact_fraction']:.0f} % | {100 * d['false_convergence_fraction']:.0f} % | "
                f"{d['mean_time_per_run_s']:.3f} | {d['mean_time_per_step_ms']:.2f} |")

    def ok(b):
        return "yes" if b else "**no**"

    lines = [
        "# AUV: object-level semantic PF vs geometric (ray-cast) PF",
        "",
        "```",
        cmd,
        "```",
        "",
        f"{s['n_runs']} runs per variant, {s['n_steps']} steps of {res.world.trajectory.dt:g} s on a "
        f"{cfg.arena.size_x:g} x {cfg.arena.size_y:g} m arena of {s['n_objects']} objects (seed {cfg.seed}), "
        f"{cfg.filter.n_particles} particles for both; detector: FOV {cfg.detector.fov_deg:g} deg, range "
        f"{cfg.detector.max_range:g} m; scanner: {cfg.scanner.n_beams} beams over {cfg.scanner.fov_deg:g} deg, range "
        f"{cfg.scanner.max_range:g} m. Errors are the estimate's x, y distance to the truth; final = last step. "
        "Time per run = the filter's steps only (predict, weight, resample, estimate), both measured in this run. "
        "'Converged at end': the estimate is compact and passes the end-of-run fit test (its last "
        f"{cfg.fit_window} observations as likely at the estimate as the likelihood's own sensor model expects, "
        f"z >= -{cfg.fit_z_min:g}; {cfg.fit_samples} simulated observations a step; not in the time per run); "
        "'compact': the estimator's claim alone; 'false': converged at the end with the truth outside the final "
        "95 % ellipse.",
        "",
        "| variant | mean final error (m) | median final (m) | p90 final (m) | mean error (m) | final yaw error (deg) | converged at end | compact at end | false convergence | time per run (s) | time per step (ms) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        row("semantic (objects)", sem),
        row(f"geometric ({cfg.scanner.n_beams} beams)", geo),
        "",
        f"Speed ratio semantic / geometric: **{ratio:.1f}x** faster. Final error, semantic minus geometric, paired "
        f"by run: {s['final_error_diff_m']:+.4f} m, standard error "
        + (f"{s['final_error_diff_se_m']:.4f} m." if s['final_error_diff_se_m'] is not None else "- (one run)."),
        "",
        "| target | result | met |",
        "|---|---|---|",
        f"| semantic >= {SPEED_TARGET:g}x faster | {shown(ratio, 1, SPEED_TARGET)}x | {ok(ratio >= SPEED_TARGET)} |",
        f"| semantic mean final error <= geometric | {shown(sem['mean_final_error_m'], 3, geo['mean_final_error_m'])} vs "
        f"{shown(geo['mean_final_error_m'], 3, sem['mean_final_error_m'])} m | "
        f"{ok(sem['mean_final_error_m'] <= geo['mean_final_error_m'])} |",
        f"| semantic mean final error < {FINAL_ERROR_TARGET_M} m | {shown(sem['mean_final_error_m'], 3, FINAL_ERROR_TARGET_M)} m | "
        f"{ok(sem['mean_final_error_m'] < FINAL_ERROR_TARGET_M)} |",
        "",
        f"Machine: {describe()}, load average {os.getloadavg()[0]:.2f} at the end, Python "
        f"{platform.python_version()}, numpy {np.__version__}; total wall time {wall:.0f} s.",
        "",
        NOTES.format(beams=cfg.scanner.n_beams, visible_line=_visible_line(res.world, cfg),
                     occlusion_line=_occlusion_line(res.world, cfg), centre_line=_centre_line(res.world, cfg)),
    ]
    text = "\n".join(lines)
    atomic_write_text(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
