"""The label-fit warning (convergence.label_fit_min) against right and wrong confirmed poses.

Two sets of flights, localized with the shipped settings:

- ``swapf_accuracy``'s scenes over Dubai tile 8 (labels rendered from the map with synthetic noise), 20
  seeds each: right poses, where the warning must stay silent. Per scene: the runs that warned, and the
  label-fit measurements at converged frames within 50 m of the truth (median, 5th percentile) and beyond.
- the demo flight segmented by the UAV segmenters of ``pipeline_demo_train_seeds`` (its folders under
  ``runs/demo/train_seeds``; run that benchmark first), localizer seeds 0-3: per run Recall@10m, the
  share of converged frames more than 50 m off, the median label fit and whether it warned.

    .venv/bin/python benchmarks/swapf_label_fit.py [--seeds 20] [--scenes fixed200,...] [--draws 0,1,2,3] [--loc-seeds 4]

Writes ``benchmarks/results/swapf_label_fit.md``. Not a timing benchmark.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

import swapf_accuracy as acc  # noqa: E402
from localize.formats import atomic_write_text  # noqa: E402
from localize.swapf.localizer import localize_flight  # noqa: E402

WARNING = "barely fit the map"


def scene_rows(names, seeds):
    wmap, _ = acc.load_dubai_tile8()
    heights = acc.building_heights(wmap, np.random.default_rng(0))
    vehicles = acc.place_vehicles(wmap, np.random.default_rng(0))
    rows = []
    for name in names:
        warned, right, wrong = [], [], []
        for seed in seeds:
            gt, tel, labels, loc_map, cfg, _ = acc.scene_inputs(acc.SCENES[name], wmap, heights, vehicles, seed, 100)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                res = localize_flight(loc_map, acc.CAM, list(zip(gt.frame.tolist(), labels)), tel, cfg, seed=seed)
            n = len(res.records)
            err = np.hypot(res.trajectory.x[:n] - gt.x[:n], res.trajectory.y[:n] - gt.y[:n])
            fit = np.array([r.label_fit for r in res.records])
            ok = np.isfinite(fit)
            right += fit[ok & (err <= 50)].tolist()
            wrong += fit[ok & (err > 50)].tolist()
            if any(WARNING in str(w.message) for w in caught):
                warned.append(seed)
            print(f"  {name} seed {seed}: warned {bool(warned and warned[-1] == seed)}", flush=True)
        rows.append((name, len(seeds), warned, right, wrong))
    return rows


def draw_rows(draws, loc_seeds):
    from localize.schema import load_config
    from localize.swapf.config import LocalizeConfig
    from localize.swapf.files import localize_from_files

    demo = ROOT / "runs" / "demo"
    rows = []
    for d in draws:
        run = demo / "train_seeds" / f"run_seed{d}"
        if not (run / "labels").is_dir():
            rows.append((d, None))
            continue
        cfg = load_config(LocalizeConfig, run / "localize_config.yaml")
        for s in loc_seeds:
            out = ROOT / "out" / "label_fit" / f"draw{d}_seed{s}"
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                m = localize_from_files(run / "map" / "map.png", run / "labels", demo / "flight" / "telemetry.csv",
                                        demo / "flight" / "camera.yaml", out, cfg, gt_path=demo / "flight" / "gt.csv",
                                        seed=s, progress=False, plots=False, warn=lambda _: None)
            rows.append((d, dict(seed=s, recall10=m.get("recall10"), wrong=m.get("converged_wrong_fraction") or 0.0,
                                 conv=m.get("convergence_frame"), fit=m.get("label_fit_median"),
                                 claimed=m.get("converged_fraction") or 0.0, withheld=m.get("frames_withheld") or 0,
                                 warned=any(WARNING in str(w.message) for w in caught))))
            print(f"  draw {d} seed {s}: {rows[-1][1]}", flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenes", default="fixed200,strong_changed,kidnap,open_land")
    ap.add_argument("--draws", default="0,1,2,3", help="pipeline_demo_train_seeds training seeds")
    ap.add_argument("--loc-seeds", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "swapf_label_fit.md"))
    a = ap.parse_args()
    t0 = time.perf_counter()
    scenes = scene_rows(a.scenes.split(","), range(a.seeds))
    draws = draw_rows([int(d) for d in a.draws.split(",") if d], range(a.loc_seeds))
    pct = lambda v, q: f"{np.percentile(v, q):.2f}" if v else "-"  # noqa: E731
    lines = ["# The label-fit warning against right and wrong confirmed poses", "",
             "command: `.venv/bin/python benchmarks/swapf_label_fit.py" + (" " + " ".join(sys.argv[1:]) if sys.argv[1:] else "") + "`",
             f"machine: {describe()}; total {time.perf_counter() - t0:.0f} s", "",
             "Label fit: on every 3rd frame of a converged stretch, the share of the frame's samples on the map whose "
             "class lies within 3 m of their projected point, as kappa against 144 fixed poses over the map (1 = all "
             "agree, 0 = chance); the warning when the median of the stretch's last 10 (5 at least) is below 0.2 "
             "(`convergence.label_fit_*`), and while it is, the frames are reported not converged "
             "(`convergence.label_fit_withhold`): 'converged' below is what is claimed, 'withheld' the frames the "
             "look-alike test confirmed that the check withheld.", "",
             "## Accuracy scenes (Dubai tile 8, labels rendered from the map with noise)", "",
             "| scene | runs | runs that warned | measurements within 50 m | median | 5th percentile | beyond 50 m | their median |",
             "|---|---|---|---|---|---|---|---|"]
    for name, n, warned, right, wrong in scenes:
        lines.append(f"| {name} | {n} | {len(warned)} {warned if warned else ''} | {len(right)} | {pct(right, 50)} | "
                     f"{pct(right, 5)} | {len(wrong)} | {pct(wrong, 50)} |")
    lines += ["", "## The demo flight, segmented by the UAV segmenters of pipeline_demo_train_seeds", "",
              "| training seed | localizer seed | converged at frame | Recall@10m | frames converged | converged frames > 50 m off | "
              "withheld | median label fit | warned |",
              "|---|---|---|---|---|---|---|---|---|"]
    for d, r in draws:
        if r is None:
            lines.append(f"| {d} | - | runs/demo/train_seeds/run_seed{d} missing: run pipeline_demo_train_seeds.py first | | | | | | |")
            continue
        rec = "-" if r["recall10"] is None else f"{r['recall10']:.1%}"
        fit = "-" if r["fit"] is None else f"{r['fit']:.2f}"
        lines.append(f"| {d} | {r['seed']} | {r['conv'] if r['conv'] is not None else '-'} | {rec} | {r['claimed']:.0%} | "
                     f"{r['wrong']:.0%} | {r['withheld']} | {fit} | {'yes' if r['warned'] else 'no'} |")
    text = "\n".join(lines) + "\n"
    print(text)
    atomic_write_text(a.out, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
