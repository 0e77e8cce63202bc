"""SWA-PF accuracy on the Dubai tile 8 map (1.0 m/px), 20 seeds per scene, printed as the paper's table.

Scenes (issue 3, benchmark 2; 'published' = our filter with the published likelihood,
'paper_config' = configs/localize/paper_fixed-alt.yaml, the published settings throughout): fixed 200 m with 5,000 particles and medium segmentation noise;
variable altitude 150-500 m with 40,000 particles and the altitude unknown; strong segmentation
noise plus 20 % of the buildings changed in the map; a kidnapping (a 500 m jump absent from the
telemetry); a flight over open land with few semantic cues; and the published likelihood against
ours on the fixed-altitude flights. Every flight starts from a uniform prior over the whole map.

    .venv/bin/python benchmarks/swapf_accuracy.py [--seeds 20] [--frames 100] [--scenes fixed200,...] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

from localize.formats import Camera, Telemetry, Trajectory  # noqa: E402
from localize.formats import atomic_write_text, wrap_angle  # noqa: E402
from localize.metrics import align, compute_metrics, format_table  # noqa: E402
from localize.schema import from_dict  # noqa: E402
from localize.swapf.config import LocalizeConfig  # noqa: E402
from localize.swapf.localizer import localize_flight  # noqa: E402
from pipelines.synth import building_heights, change_map, load_dubai_tile8, make_flight, place_vehicles, render_flight  # noqa: E402

CAM = Camera(512, 512, 60.0)


def _concat(a: Trajectory, b: Trajectory) -> Trajectory:
    n = len(a)
    return Trajectory(np.arange(n + len(b)), np.r_[a.x, b.x], np.r_[a.y, b.y], np.r_[a.alt, b.alt], np.r_[a.yaw, b.yaw])


def kidnap_flight(wmap, n, seed):
    """Two flights joined: at frame n/2 the vehicle jumps >= 500 m; the telemetry does not show it."""
    h = n // 2
    gt1, tel1 = make_flight(wmap, h, seed=seed, altitude=200.0, camera=CAM)
    for s2 in range(seed * 100 + 1, seed * 100 + 200):
        gt2, tel2 = make_flight(wmap, n - h, seed=s2, altitude=200.0, camera=CAM)
        if np.hypot(gt2.x[0] - gt1.x[-1], gt2.y[0] - gt1.y[-1]) >= 500:
            break
    gt = _concat(gt1, gt2)
    t = np.r_[tel1.t, tel1.t[-1] + (tel1.t[1] - tel1.t[0]) + tel2.t - tel2.t[0]]
    tel = Telemetry(gt.frame.copy(), t, np.r_[tel1.vx, tel2.vx], np.r_[tel1.vy, tel2.vy],
                    np.r_[tel1.yaw_rate, tel2.yaw_rate], np.r_[tel1.alt, tel2.alt])
    return gt, tel, h


def open_land_flight(n):
    """A straight flight over the open land in the south-west of tile 8 (few semantic cues)."""
    from localize.camera import integrate_odometry

    vx = np.full(n, 6.0)
    xs, ys, ws = integrate_odometry(260.0, 1230.0, np.pi / 2, vx, np.zeros(n), np.zeros(n), np.ones(n - 1))
    gt = Trajectory(np.arange(n), xs, ys, np.full(n, 150.0), ws)
    tel = Telemetry(gt.frame.copy(), np.arange(n, dtype=float), vx, np.zeros(n), np.zeros(n), np.full(n, 150.0))
    return gt, tel


SCENES = {
    "fixed200": dict(alt=200.0, n=5000, noise="medium", change=0.0),
    "variable": dict(alt=(150.0, 500.0), n=40000, noise="medium", change=0.0, no_alt=True),
    "strong_changed": dict(alt=200.0, n=5000, noise="strong", change=0.2),
    "kidnap": dict(alt=200.0, n=5000, noise="medium", change=0.0, kidnap=True),
    "open_land": dict(alt=150.0, n=5000, noise="medium", change=0.0, open_land=True),
    "published": dict(alt=200.0, n=5000, noise="medium", change=0.0, likelihood="published"),
    "paper_config": dict(alt=200.0, n=5000, noise="medium", change=0.0, config="configs/localize/paper_fixed-alt.yaml"),
}


def scene_inputs(spec, wmap, heights, vehicles, seed, frames, overrides=()):
    """One run's inputs: (gt, telemetry, label frames, localization map, config, kidnap frame or None);
    ``overrides`` (``key.path=value``) apply on top of the scene's config."""
    rng = np.random.default_rng(1000 + seed)
    kidnap_at = None
    if spec.get("kidnap"):
        gt, tel, kidnap_at = kidnap_flight(wmap, frames, seed)
    elif spec.get("open_land"):
        gt, tel = open_land_flight(min(frames, 40))
    else:
        gt, tel = make_flight(wmap, frames, seed=seed, altitude=spec["alt"], camera=CAM, with_alt=not spec.get("no_alt"))
    labels = render_flight(wmap, CAM, gt, heights=heights, vehicles=vehicles, noise=spec["noise"], rng=rng)
    loc_map = wmap
    if spec["change"] > 0:
        loc_map, _ = change_map(wmap, np.random.default_rng(2000 + seed), fraction=spec["change"])
    if "config" in spec:
        from localize.schema import load_config

        cfg = load_config(LocalizeConfig, ROOT / spec["config"], overrides)
    else:
        from localize.schema import apply_overrides

        cfg_d = {"filter": {"n_particles": spec["n"]}}
        if "likelihood" in spec:
            cfg_d["sensor"] = {"likelihood": spec["likelihood"]}
        cfg = from_dict(LocalizeConfig, apply_overrides(cfg_d, overrides), f"--set {' '.join(overrides)}" if overrides else "<config>")
    return gt, tel, labels, loc_map, cfg, kidnap_at


def run_scene(name, spec, wmap, heights, vehicles, seeds, frames, overrides=()):
    rows = []
    for seed in seeds:
        gt, tel, labels, loc_map, cfg, kidnap_at = scene_inputs(spec, wmap, heights, vehicles, seed, frames, overrides)
        t0 = time.perf_counter()
        res = localize_flight(loc_map, CAM, list(zip(gt.frame.tolist(), labels)), tel, cfg, seed=seed)
        m = compute_metrics(res.trajectory, gt, res.covariances)
        m["fit_s"] = res.fit_seconds
        m["finish_s"] = time.perf_counter() - t0
        m["median_step_ms"] = float(np.median([r.step_ms for r in res.records[1:]]))
        m["seed"] = seed
        m["particles"] = cfg.filter.n_particles  # what ran (a --set filter.n_particles included)
        ie, ig = align(res.trajectory, gt)
        # the frames with an estimate, as compute_metrics counts them (its convergence_index indexes these)
        has = np.isfinite(res.trajectory.x[ie]) & np.isfinite(res.trajectory.y[ie])
        ie, ig = ie[has], ig[has]
        conv_err = np.hypot(res.trajectory.x[ie] - gt.x[ig], res.trajectory.y[ie] - gt.y[ig])
        m["_conv_err_m"] = conv_err[res.trajectory.converged[ie]]  # this run's converged frames, for pooling
        if m["convergence_index"] is not None:  # this run's frames from its first convergence on, for pooling
            k = m["convergence_index"]
            m["_err_m"] = conv_err[k:]
            m["_yaw_err_deg"] = np.degrees(np.abs(wrap_angle(res.trajectory.yaw[ie] - gt.yaw[ig])))[k:]
        if kidnap_at is not None:
            err = np.hypot(res.trajectory.x - gt.x, res.trajectory.y - gt.y)
            ok = res.trajectory.converged & (err <= 10.0)
            after = np.nonzero(ok[kidnap_at:])[0]
            m["reconverged_after_frames"] = int(after[0]) if after.size else None
            m["converged_before_kidnap"] = bool(ok[:kidnap_at].any())
            wrong = res.trajectory.converged[kidnap_at:] & (err[kidnap_at:] > 50.0)
            m["confident_wrong_after_kidnap"] = int(wrong.sum())
        rows.append(m)
        print(f"  {name} seed {seed}: conv@{m['convergence_index']} rmse {m['rmse_m']} rec10 {m['recall10']} "
              f"rec10_all {m['recall10_all']:.3f} yaw {m['yaw_rmse_deg']} alt_rel {m['alt_rel_error']} "
              f"conv_wrong {m['converged_wrong_fraction']:.3f} {m['finish_s']:.1f}s"
              + (f" reconv {m['reconverged_after_frames']}" if kidnap_at is not None else ""), flush=True)
    return rows


def summarize(name, rows, spec):
    def vals(k):
        return [r[k] for r in rows if r.get(k) is not None]

    conv = [r["convergence_index"] for r in rows]
    err = np.concatenate([r["_err_m"] for r in rows if "_err_m" in r] or [np.zeros(0)])
    yaw = np.concatenate([r["_yaw_err_deg"] for r in rows if "_yaw_err_deg" in r] or [np.zeros(0)])
    conv_err = np.concatenate([r["_conv_err_m"] for r in rows] or [np.zeros(0)])
    s = {
        "scene": name,
        "runs": len(rows),
        "particles": rows[0]["particles"] if rows else spec["n"],
        "fit_s": float(np.mean(vals("fit_s"))),
        "finish_s": float(np.mean(vals("finish_s"))),
        "step_ms": float(np.median(vals("median_step_ms"))),
        "converged_runs": sum(c is not None for c in conv),
        "conv_within_10": float(np.mean([c is not None and c <= 10 for c in conv])),
        "conv_frame_median": float(np.median([c for c in conv if c is not None])) if any(c is not None for c in conv) else None,
        # pooled over the runs' frames from their first convergence on (a run converged for 90 frames
        # weighs 9 times one converged for 10); the other columns are means over the runs
        "rmse_m": float(np.sqrt(np.mean(err ** 2))) if err.size else None,
        "median_m": float(np.median(err)) if err.size else None,
        "recall10": float(np.mean(err <= 10.0)) if err.size else None,
        "recall10_all": float(np.mean(vals("recall10_all"))),
        "yaw_rmse_deg": float(np.sqrt(np.mean(yaw ** 2))) if yaw.size else None,
        "alt_rel_error": float(np.mean(vals("alt_rel_error"))) if vals("alt_rel_error") else None,
        # pooled too: of all the runs' converged frames, those more than 50 m off
        "converged_wrong": float(np.mean(conv_err > 50.0)) if conv_err.size else 0.0,
        "ellipse95": float(np.mean(vals("ellipse95_coverage"))) if vals("ellipse95_coverage") else None,
        "converged_fraction": float(np.mean(vals("converged_fraction"))),
    }
    if "reconverged_after_frames" in rows[0]:
        # "converged again" needs a convergence before the jump: runs still searching then are counted
        # apart (their first convergence after the jump is not a recovery)
        tracking = [r for r in rows if r["converged_before_kidnap"]]
        rc = [r["reconverged_after_frames"] for r in tracking]
        s["kidnap_tracking_runs"] = len(tracking)
        s["reconv_within_20"] = float(np.mean([c is not None and c <= 20 for c in rc])) if rc else None
        s["reconv_median"] = float(np.median([c for c in rc if c is not None])) if any(c is not None for c in rc) else None
        s["kidnap_not_tracking_seeds"] = [r["seed"] for r in rows if not r["converged_before_kidnap"]]
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "swapf_accuracy.md"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="localizer config override for every scene, e.g. --set sensor.sigma_spread_factor=0.5 "
                         "(with --out elsewhere: the results file records the shipped settings)")
    args = ap.parse_args()
    wmap, _ = load_dubai_tile8()
    heights = building_heights(wmap, np.random.default_rng(0))
    vehicles = place_vehicles(wmap, np.random.default_rng(0))
    summaries, all_rows = [], {}
    t_all = time.perf_counter()
    for name in args.scenes.split(","):
        spec = SCENES[name]
        print(f"scene {name}", flush=True)
        rows = run_scene(name, spec, wmap, heights, vehicles, range(args.seeds), args.frames, args.set)
        all_rows[name] = rows
        summaries.append(summarize(name, rows, spec))
    cols = [("scene", "scene", ""), ("runs", "runs", "d"), ("converged_runs", "runs converged", "d"),
            ("particles", "N", "d"), ("fit_s", "fit (s)", ".2f"),
            ("finish_s", "finish (s)", ".1f"), ("step_ms", "frame (ms)", ".1f"),
            ("conv_within_10", "conv. <= 10 frames", ".0%"), ("conv_frame_median", "conv. frame (median)", ".0f"),
            ("rmse_m", "RMSE (m)", ".2f"), ("median_m", "median (m)", ".2f"), ("recall10", "Recall@10m", ".1%"),
            ("recall10_all", "Recall@10m all frames", ".1%"), ("yaw_rmse_deg", "yaw RMSE (deg)", ".2f"),
            ("alt_rel_error", "alt. error", ".1%"), ("converged_wrong", "converged & > 50 m", ".1%"),
            ("ellipse95", "truth in 95 % ellipse", ".0%"), ("converged_fraction", "frames converged", ".0%")]
    table = format_table(summaries, cols)
    extra = [f"- kidnap: of the {s['kidnap_tracking_runs']} runs converged (within 10 m) before the jump, "
             f"{s['reconv_within_20']:.0%} re-converged within 20 frames of it (median {s['reconv_median']} frames); "
             f"not converged before the jump, so not counted: seeds {s['kidnap_not_tracking_seeds'] or 'none'}"
             for s in summaries if s.get("reconv_within_20") is not None]
    cmd = "command: `.venv/bin/python benchmarks/swapf_accuracy.py" + (" " + " ".join(sys.argv[1:]) if sys.argv[1:] else "") + "`"
    text = "\n".join([
        "# SWA-PF accuracy, Dubai tile 8 map (1.0 m/px), uniform prior over the whole map", "", cmd,
        f"machine: {describe()}; load average at the start: {os.getloadavg()[0]:.2f}; total {time.perf_counter() - t_all:.0f} s", "",
        f"{args.seeds} seeds per scene, {args.frames} frames at 1 Hz ({min(args.frames, 40)} for open_land), camera 512 x 512, "
        "60 deg. Errors from each run's first convergence on; RMSE, median, Recall@10m and yaw RMSE pooled over those "
        "frames of the runs that converge ('runs converged'), 'alt. error' and 'truth in 95 % ellipse' means over "
        "those runs; 'frame (ms)' the median of the runs' median frame times; the other columns means over "
        "all the runs. 'Recall@10m all frames': every frame's estimate, claimed converged or not (a run that never "
        "converges counts there too); a run that never converges counts as 0 in 'conv.' and 'frames converged', "
        "and 'conv. frame (median)' is over the runs that converge. "
        "'converged & > 50 m': of the converged frames of all runs (pooled), those wrong by more than 50 m.", "",
        table, "", *extra, ""])
    print(text)
    atomic_write_text(args.out, text)
    atomic_write_text(Path(args.out).with_suffix(".json"), json.dumps({"summaries": summaries, "runs": {
        scene: [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows] for scene, rows in all_rows.items()}},
        indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
