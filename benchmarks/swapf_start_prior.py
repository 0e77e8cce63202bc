"""SWA-PF with a start prior (``init.start_*``: e.g. the last GNSS fix) against the uniform prior, same flights.

The fixed200 scene of ``swapf_accuracy.py`` (Dubai tile 8, 200 m, 5,000 particles, medium segmentation
noise), 20 seeds, four starts: the whole map (the record's setting); a start given ``--offset`` m off
the true one in a seeded random direction, standard deviation ``--sigma`` m, heading unknown; the same
with the heading known to within a seeded error of 10 deg (sigma 15 deg); and a wrong start,
``--wrong`` m off (the share of fresh poses drawn over the whole map must outvote it without a
confident wrong frame). Results in benchmarks/results/swapf_start_prior.md::

    .venv/bin/python benchmarks/swapf_start_prior.py [--seeds 20] [--frames 100] [--offset 40] [--sigma 50] [--wrong 400]
        [--set KEY=VALUE ...]   (e.g. --set search.enabled=true: the track search on, as in the demo config)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402
from swapf_accuracy import CAM, SCENES, scene_inputs  # noqa: E402

from localize.formats import atomic_write_text  # noqa: E402
from localize.metrics import compute_metrics  # noqa: E402
from localize.swapf.localizer import localize_flight  # noqa: E402
from pipelines.synth import building_heights, load_dubai_tile8, place_vehicles  # noqa: E402


def start_point(gt, seed: int, off: float, extent) -> list[float]:
    """The true start moved ``off`` m in a direction drawn from the seed, kept on the map."""
    a = np.random.default_rng(3000 + seed).uniform(0, 2 * np.pi)
    return [float(np.clip(gt.x[0] + off * np.cos(a), 0, extent[0])), float(np.clip(gt.y[0] + off * np.sin(a), 0, extent[1]))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--offset", type=float, default=40.0, help="the given start's distance from the true one (m)")
    ap.add_argument("--sigma", type=float, default=50.0, help="init.start_sigma_m")
    ap.add_argument("--wrong", type=float, default=400.0, help="the wrong start's distance from the true one (m)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a localizer config override for every run, e.g. --set search.enabled=true (repeatable)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "swapf_start_prior.md"))
    args = ap.parse_args()
    t_all = time.perf_counter()
    wmap, _ = load_dubai_tile8()
    heights = building_heights(wmap, np.random.default_rng(0))
    vehicles = place_vehicles(wmap, np.random.default_rng(0))
    variants = [("whole map (no prior)", None, False),
                (f"start {args.offset:g} m off, sigma {args.sigma:g} m", args.offset, False),
                (f"start {args.offset:g} m off, sigma {args.sigma:g} m, heading within 10 deg", args.offset, True),
                (f"wrong start: {args.wrong:g} m off, sigma {args.sigma:g} m", args.wrong, False)]
    rows, per_seed = [], []
    for name, off, heading in variants:
        runs = []
        for seed in range(args.seeds):
            gt, tel, labels, loc_map, cfg, _ = scene_inputs(SCENES["fixed200"], wmap, heights, vehicles, seed, args.frames,
                                                            tuple(args.overrides))
            if off is not None:
                cfg.init.start_xy_m = start_point(gt, seed, off, loc_map.extent_m)
                cfg.init.start_sigma_m = args.sigma
            if heading:
                err = np.random.default_rng(4000 + seed).normal(0.0, 10.0)
                cfg.init.start_yaw_deg = float(np.degrees(gt.yaw[0]) + err)
            res = localize_flight(loc_map, CAM, list(zip(gt.frame.tolist(), labels)), tel, cfg, seed=seed)
            m = compute_metrics(res.trajectory, gt, res.covariances)
            runs.append(m)
            print(f"  {name} seed {seed}: conv@{m['convergence_index']} rec10 {m['recall10']} "
                  f"wrong {m['converged_wrong_fraction']:.3f}", flush=True)
        per_seed.append(runs)
        conv = [m["convergence_index"] for m in runs]
        done = [c for c in conv if c is not None]
        rec = [m["recall10"] for m in runs if m["recall10"] is not None]
        rows.append((name, f"{100 * sum(c is not None and c <= 10 for c in conv) / len(conv):.0f}%",
                     f"{statistics.median(done):g}" if done else "-", f"{max(done) if done else '-'}",
                     f"{100 * np.mean(rec):.1f}% ({len(rec)} runs)" if rec else "- (0 runs)",
                     f"{100 * np.mean([m['recall10_all'] for m in runs]):.1f}%",
                     f"{100 * np.mean([m['converged_wrong_fraction'] for m in runs]):.1f}%",
                     f"{100 * np.mean([m['converged_fraction'] for m in runs]):.0f}%"))
    cmd = " ".join(["benchmarks/swapf_start_prior.py"] + sys.argv[1:])
    lines = ["# SWA-PF with a start prior (init.start_*) against the uniform prior, fixed200 flights", "",
             f"Command: `.venv/bin/python {cmd}`", "",
             f"Machine: {describe()}; total {time.perf_counter() - t_all:.0f} s.", "",
             f"Scene: `swapf_accuracy.py`'s fixed200 (Dubai tile 8, 1.0 m/px, 200 m, 5,000 particles, medium "
             f"segmentation noise), seeds 0-{args.seeds - 1}, {args.frames} frames each"
             f"{'; config overrides: ' + ' '.join(args.overrides) if args.overrides else ''}; the same flights and "
             "filter seeds in every row. A given start lies the stated distance from the true one, in a direction "
             "drawn from the seed; a given heading is the true one plus a seeded N(0, 10 deg) error. "
             "'conv. frame': the first frame the filter confirms; Recall@10m from it on, the mean of the runs' own "
             "(over the runs that converge, their number in brackets; swapf_accuracy.md pools their frames instead); "
             "'converged & > 50 m': each run's share of its converged frames that are more than 50 m off, "
             "averaged over the runs.", "",
             "| start | conv. <= 10 frames | conv. frame (median) | conv. frame (latest) | Recall@10m | "
             "Recall@10m all frames | converged & > 50 m | frames converged |",
             "|---|---|---|---|---|---|---|---|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    lines += ["", "Per seed: the first confirmed frame, and in brackets the share of its converged frames more than "
              "50 m off where there are any ('-': never confirmed).", "",
              "| seed | " + " | ".join(name for name, _, _ in variants) + " |", "|---|" + "---|" * len(variants)]
    for seed in range(args.seeds):
        cells = []
        for runs in per_seed:
            m = runs[seed]
            c = "-" if m["convergence_index"] is None else str(m["convergence_index"])
            w = m["converged_wrong_fraction"]
            cells.append(c + (f" ({100 * w:.1f} %)" if w > 0 else ""))
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
