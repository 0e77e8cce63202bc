"""Benchmark: the whole demo's stage timings (first run, later run, forced rerun) and its accuracy.

Command (results in benchmarks/results/pipeline_demo.md)::

    .venv/bin/python benchmarks/pipeline_demo.py [--fresh] [--seeds 6]

``--fresh`` deletes the demo checkpoints, their training data and the demo outputs first, so the first
run includes rendering the training frames and training SegFormer-B0 and the U-Net (what a fresh
clone's ``make demo`` does). Then ``swapf demo`` runs three times in this process: first run, later run
(everything up to date: the stages are skipped), and ``--force`` (map, segmentation and localization
redone, the checkpoints and the flight reused). Each run's ``runs/demo/run/demo_timing.json`` is
collected; the load average is printed because the 2 cores are shared. Last, the localizer alone runs
again on the demo's label frames and map with seeds 0 .. ``--seeds``-1 (the demo itself uses seed 0),
so that one seed's luck is not the result.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe, shown  # noqa: E402

DEMO_CHECKPOINT = ROOT / "checkpoints" / "segformer_b0_dubai-uav7-256_demo"  # the run of pipelines.demo.SEG_CONFIG
MAP_CHECKPOINT = ROOT / "checkpoints" / "unet_vgg16_dubai-sat4_demo"  # the run of pipelines.demo.MAP_CONFIG

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


def run_demo(extra: list[str]) -> dict:
    from pipelines.cli import main as cli

    t0 = time.perf_counter()
    rc = cli(["demo", "--no-progress", *extra])
    wall = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"swapf demo {' '.join(extra)} failed with exit code {rc}")
    timing = json.loads((ROOT / "runs" / "demo" / "run" / "demo_timing.json").read_text())
    timing["wall_seconds"] = round(wall, 1)
    return timing


def localizer_seeds(run: Path, map_path: Path, cfg, n: int, scratch: Path) -> list[dict]:
    """The localizer alone on ``run``'s label frames and ``map_path``, seeds 0..n-1 (the demo flight's
    telemetry, camera and ground truth; the localizer settings ``swapf run`` resolves from the demo config,
    with the class reliability of its UAV checkpoint); outputs under ``scratch``."""
    from localize.swapf.files import localize_from_files
    from pipelines.run import localizer_config

    flight = Path(cfg.inputs.video).parent
    loc = localizer_config(cfg)[0]
    return [localize_from_files(map_path, run / "labels", flight / "telemetry.csv", flight / "camera.yaml",
                                scratch / str(seed), loc, gt_path=flight / "gt.csv", seed=seed,
                                progress=False, plots=False) for seed in range(n)]


def seed_sweep(n: int, f) -> list[str]:
    """The localizer alone on the demo's label frames and map, seeds 0..n-1 (scratch outputs under runs/)."""
    from pipelines.config import load_pipeline_config
    from pipelines.demo import PIPE_CONFIG

    cfg = load_pipeline_config(str(PIPE_CONFIG))
    run = Path(cfg.out_dir)
    map_path = Path(cfg.inputs.map) if cfg.inputs.map else run / "map" / "map.png"  # the map the demo localized on
    lines = ["", f"## Localizer seeds 0-{n - 1} on the demo's label frames and map", "",
             f"`localize_from_files` with the demo config's localizer settings on `{run / 'labels'}` and "
             f"`{map_path}` (seed 0 is the demo's own run).", "",
             "| seed | converged at frame | frames converged | Recall@10m | Recall@10m all | RMSE (m) | wrong by > 50 m (converged frames) "
             "| truth in 95 % ellipse (converged frames) |",
             "|---|---|---|---|---|---|---|---|"]
    for seed, m in enumerate(localizer_seeds(run, map_path, cfg, n, ROOT / "runs" / "demo" / "seeds")):
        lines.append(f"| {seed} | {f(m.get('convergence_frame'), 'd')} | {f(m.get('converged_fraction'), '.1%')} | "
                     f"{f(m.get('recall10'), '.1%')} | "
                     f"{f(m.get('recall10_all'), '.1%')} | {f(m.get('rmse_m'), '.2f')} | {f(m.get('converged_wrong_fraction'), '.1%')} | "
                     f"{f(m.get('ellipse95_coverage'), '.0%')} |")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fresh", action="store_true", help="delete the demo checkpoints, training data and outputs first")
    ap.add_argument("--seeds", type=int, default=6, help="localizer seeds 0..N-1 rerun on the demo's labels (default 6)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "pipeline_demo.md")
    a = ap.parse_args()
    os.chdir(ROOT)
    if a.fresh:
        for p in (DEMO_CHECKPOINT, MAP_CHECKPOINT, ROOT / "out" / "demo", ROOT / "runs" / "demo"):
            shutil.rmtree(p, ignore_errors=True)
    runs = [("first run" + (" (fresh: trains both segmenters)" if a.fresh else ""), run_demo([])),
            ("later run (up to date)", run_demo([])),
            ("later run with --force (map, segment, localize redone)", run_demo(["--force"]))]
    from localize.metrics import format_table
    from pipelines.report import unlabeled_note

    lines = ["# pipeline_demo: `swapf demo` (make demo) stage timings and accuracy", "",
             f"Command: `.venv/bin/python benchmarks/pipeline_demo.py{' --fresh' if a.fresh else ''}"
             f"{f' --seeds {a.seeds}' if a.seeds != 6 else ''}`", "",
             f"{describe()}, shared with other jobs (load averages below). Budgets: first run <= 15 min "
             "including training, later runs <= 2 min, Recall@10m >= 95 %.", "",
             "| run | wall (s) | training (s) | flight render (s) | pipeline (s) | load avg start -> end | Recall@10m | Recall@10m all | RMSE (m) "
             "| truth in 95 % ellipse |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
    for name, t in runs:
        m = t["metrics"]
        # a skipped localize stage reports its last run's metrics: shown, but marked as not of this run
        kept = any(st.get("stage") == "localize" and st.get("status") == "skipped" for st in t["stages"])
        g = (lambda v, fmt: f(v, fmt) + (" (last run)" if v is not None else "")) if kept else f
        lines.append(f"| {name} | {t['wall_seconds']:.1f} | {t['train_seconds']:.1f} | {t['flight_seconds']:.1f} | "
                     f"{t['pipeline_seconds']:.1f} | {t['load_average_start'][0]:.2f} -> {t['load_average_end'][0]:.2f} | "
                     f"{g(m.get('recall10'), '.1%')} | {g(m.get('recall10_all'), '.1%')} | {g(m.get('rmse_m'), '.2f')} | "
                     f"{g(m.get('ellipse95_coverage'), '.0%')} |")
    # the verdict comes from the last run that localized (the first one may have kept an earlier run's
    # localization: its stage is skipped when config and inputs are unchanged, even if the code changed)
    ran = [t for _, t in runs if any(st.get("stage") == "localize" and st.get("status") == "ran" for st in t["stages"])]
    m0 = (ran[-1] if ran else runs[0][1])["metrics"]
    if m0.get("recall10") is not None:
        lines += ["", f"Recall@10m >= 95 %: {shown(m0['recall10'], 1, 0.95, scale=100)}% "
                  f"({'met' if m0['recall10'] >= 0.95 else 'missed'}), over "
                  f"the frames from the first convergence (frame {m0.get('convergence_frame')}) on; over all frames "
                  f"{m0['recall10_all']:.1%} (the estimate of a frame before convergence counts too)."]
    else:  # a flight that never converges misses the target; the line must not vanish
        lines += ["", f"Recall@10m >= 95 %: missed (the localizer never converged; over all frames "
                  f"{m0.get('recall10_all', 0.0):.1%})."]
    def measured(stages):  # a skipped stage carries its last run's seconds: not a time of this run
        return [dict(s, seconds=None, note="; ".join(x for x in (s.get("note"), f"took {s['seconds']:.1f} s when it last ran")
                                                     if x)) if s.get("status") == "skipped" and s.get("seconds") is not None
                else s for s in stages]

    for name, t in runs:
        lines += ["", f"## Stages: {name}", "", format_table(measured(t["stages"]), [
            ("stage", "stage", ""), ("status", "status", ""), ("seconds", "seconds", ".1f"), ("note", "note", "")])]
    seg = runs[-1][1].get("segmentation")
    if seg:
        lines += ["", "## Segmentation of the demo flight against its true label frames", "",
                  f"pixel accuracy {seg['pixel_accuracy']:.1%}, mIoU {seg['mIoU']:.3f}; per class: "
                  + ", ".join(f"{c} {'-' if v is None else f'{v:.2f}'}" for c, v in seg["iou"].items())]
    mq = runs[-1][1].get("map_quality")
    if mq:
        lines += ["", "## The demo's semantic map (the U-Net's segmentation of tile 8) against the dataset's tile 8 mask", "",
                  f"pixel accuracy {mq['pixel_accuracy']:.1%}, mIoU {mq['mIoU']:.3f}; per class: "
                  + ", ".join(f"{c} {'-' if v is None else f'{v:.2f}'}" for c, v in mq["iou"].items())
                  + (f"; {mq['excluded']:.1%} of the mask ({', '.join(mq['excluded_classes'])}) left out (no such class "
                     "in the map)" if mq.get("excluded_classes") else "") + unlabeled_note(mq, "the map")]
    trained_here = any(t.get("trained") for _, t in runs)
    for what, ckd in (("UAV segmenter (SegFormer-B0)", DEMO_CHECKPOINT), ("satellite segmenter (U-Net)", MAP_CHECKPOINT)):
        ck = ckd / "metrics.json"
        if not ck.is_file():
            continue
        sm = json.loads(ck.read_text())
        v = sm.get("val") or {}
        when = "" if trained_here else " (trained in an earlier run: this run reused the checkpoint)"
        lines += ["", f"## The demo's {what}: `{ckd.relative_to(ROOT)}/metrics.json`{when}", "",
                  f"{sm.get('steps')} of {sm.get('planned_steps', '?')} planned optimizer steps in {sm.get('train_seconds')} s, "
                  f"precision {sm.get('precision')}; validation (held-out parts of tiles 1-7): mIoU "
                  f"{f(v.get('mIoU'), '.3f')}, pixel accuracy {f(v.get('pixel_accuracy'), '.1%')}"
                  + (f"; **stopped early** {sm['stopped_early']}" if sm.get("stopped_early") else "; schedule finished")]
    ref = runs[-1][1].get("reference_true_labels")
    if ref:
        lines += ["", "## The same localizer on the flight's true label frames (`reference_true_labels`)", "",
                  f"converged at frame {ref.get('convergence_frame')}, {f(ref.get('converged_fraction'), '.1%')} of the "
                  f"frames converged; Recall@10m {f(ref.get('recall10'), '.1%')}, "
                  f"all frames {f(ref.get('recall10_all'), '.1%')}; RMSE {f(ref.get('rmse_m'), '.2f')} m; truth in the 95 % "
                  f"ellipse in {f(ref.get('ellipse95_coverage'), '.0%')} of its converged frames: what a perfect "
                  "UAV segmenter would give on this flight and map."]
    if a.seeds > 0:
        lines += seed_sweep(a.seeds, f)
    from localize.formats import atomic_write_text

    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
