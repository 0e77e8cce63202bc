"""Benchmark: the demo's localizer settings on held-out flights over tile 8 (not the demo's own flight).

Command (results in benchmarks/results/pipeline_demo_heldout.md)::

    .venv/bin/python benchmarks/pipeline_demo_heldout.py [--flights 1 2 3 4] [--seeds 3]
        [--floors 4 3 2.5 2] [--sigmas 6 4 3] [--search off on] [--reliability off on]

The demo config sets localizer values of its own (``sensor.floor``: map and labels are both
segmentations). To choose them without tuning on the flight the demo reports, this renders other
flights over Dubai tile 8 exactly as the demo renders its own (``pipelines.demo.ensure_flight`` with
flight seeds 1.., into ``runs/demo/heldout/``), segments each with the demo's UAV segmenter, and
localizes their true and their segmented label frames on the demo's U-Net map with the demo config's
localizer settings, one row per ``sensor.floor`` value, ``sensor.sigma_m`` value (``--sigmas``; default: the
demo config's) and ``search.enabled`` state (``--search``: the
exhaustive track search off / on; default: as the demo config has it) and class reliability state
(``--reliability``: the segmented frames weighed by the UAV checkpoint's validation confusion, as
``segment.class_reliability`` does in ``swapf run``; default: as the demo config has it), localizer seeds
0..``--seeds``-1 per flight.
Needs the demo's checkpoints and map (run ``make demo`` first).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

SCRATCH = ROOT / "runs" / "demo" / "heldout"


def _ellipse_cell(coverages) -> str:
    """'mean % (lowest %)' over the runs with a coverage (those that converge), '-' without any."""
    c = [v for v in coverages if v is not None]
    return f"{statistics.mean(c):.0%} (lowest {min(c):.0%})" if c else "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flights", type=int, nargs="+", default=[1, 2, 3, 4], help="flight seeds (the demo's is 0)")
    ap.add_argument("--seeds", type=int, default=3, help="localizer seeds 0..N-1 per flight (default 3)")
    ap.add_argument("--floors", type=float, nargs="+", default=[4.0, 3.0, 2.5, 2.0], help="sensor.floor values")
    ap.add_argument("--sigmas", type=float, nargs="+", default=None,
                    help="sensor.sigma_m values (the converged distance scale, metres; default: the demo config's)")
    ap.add_argument("--search", nargs="+", choices=["off", "on"], default=None,
                    help="search.enabled per row (default: the demo config's)")
    ap.add_argument("--reliability", nargs="+", choices=["off", "on"], default=None,
                    help="segment.class_reliability per row (default: the demo config's)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "pipeline_demo_heldout.md")
    a = ap.parse_args()
    if 0 in a.flights:
        ap.error("--flights: 0 is the demo's own flight, not a held-out one")
    os.chdir(ROOT)
    import dataclasses

    from localize.formats import atomic_write_text
    from localize.swapf.files import localize_from_files
    from pipelines.config import load_pipeline_config
    from pipelines.demo import PIPE_CONFIG, ensure_flight
    from pipelines.run import localizer_config
    from pipelines.segment_video import segment_video

    t0 = time.perf_counter()
    cfg = load_pipeline_config(str(PIPE_CONFIG))
    map_path = Path(cfg.out_dir) / "map" / "map.png"
    ckpt = Path(cfg.segment.checkpoint)
    if not map_path.is_file() or not (ckpt / "model.safetensors").is_file():
        raise SystemExit(f"{map_path} or {ckpt}: missing; run `make demo` first")
    flights = {}
    for s in a.flights:
        out = ensure_flight(SCRATCH / f"flight{s}", seed=s, progress=False)
        segment_video(ckpt, out / "video.mp4", out / "segmented", batch=4, backend="onnx", overwrite=True, progress=False)
        flights[s] = out
    lines = ["# pipeline_demo_heldout: the demo's localizer settings on held-out flights over tile 8", "",
             f"Command: `.venv/bin/python benchmarks/pipeline_demo_heldout.py --flights {' '.join(map(str, a.flights))} "
             f"--seeds {a.seeds} --floors {' '.join(f'{v:g}' for v in a.floors)}"
             + (f" --sigmas {' '.join(f'{v:g}' for v in a.sigmas)}" if a.sigmas else "")
             + (f" --search {' '.join(a.search)}" if a.search else "")
             + (f" --reliability {' '.join(a.reliability)}" if a.reliability else "") + "`", "",
             f"{describe()}. Flights rendered as the demo's (150 frames, 256 px, 60 deg, 200 m) with flight seeds "
             f"{', '.join(map(str, a.flights))}; the demo's own flight (seed 0) is not used. Each flight's true label frames "
             f"and its frames segmented by `{ckpt}` are localized on the demo's U-Net map `{map_path}` with the demo "
             f"config's localizer settings and the `sensor.floor`, `sensor.sigma_m`, `search.enabled` (the exhaustive track search) and "
             f"`segment.class_reliability` (segmented frames only) of the row, localizer seeds 0-{a.seeds - 1} "
             f"({len(a.flights) * a.seeds} runs per cell). Recall@10m over each run's frames from its first convergence "
             "on, averaged over the runs (a run that never converges counts 0); 'all': over all 150 frames (the "
             "estimate of a frame before convergence counts too); 'conv.': the median first converged frame of the "
             "runs that converge; 'wrong': runs with a converged frame more than 50 m off; 'ellipse': the share of "
             "a run's converged frames whose truth lies in its 95 % ellipse, the mean over the runs that converge "
             "and the lowest run's.", "",
             "| sensor.floor | sensor.sigma_m | search | reliability | true frames: Recall@10m | per flight | all | conv. | wrong | never "
             "| ellipse | segmented frames: Recall@10m | per flight | all | conv. | wrong | never | ellipse |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    demo_search = "on" if cfg.localize.search.enabled else "off"
    demo_rel = "on" if cfg.segment.class_reliability else "off"
    true_cells: dict = {}
    demo_sigma = cfg.localize.sensor.sigma_m
    for floor, sigma, search, rel in [(f, g, s, r) for f in a.floors for g in (a.sigmas or [demo_sigma])
                                      for s in (a.search or [demo_search]) for r in (a.reliability or [demo_rel])]:
        sensor = dataclasses.replace(cfg.localize.sensor, floor=floor, sigma_m=sigma,
                                     sigma_max_m=max(sigma, cfg.localize.sensor.sigma_max_m))
        loc = dataclasses.replace(cfg.localize, sensor=sensor,
                                  search=dataclasses.replace(cfg.localize.search, enabled=search == "on"))
        # the segmented frames with the class reliability of the UAV checkpoint, as `swapf run` weighs them;
        # the true label frames without (true labels are right)
        seg_loc = localizer_config(dataclasses.replace(cfg, localize=loc, segment=dataclasses.replace(
            cfg.segment, class_reliability=rel == "on")))[0]
        cells = []
        for kind in ("labels", "segmented"):
            if kind == "labels" and (floor, sigma, search) in true_cells:  # reliability: segmented frames only
                cells += true_cells[(floor, sigma, search)]
                continue
            per, runs = {}, []
            for s, fl in flights.items():
                for seed in range(a.seeds):
                    m = localize_from_files(map_path, fl / kind, fl / "telemetry.csv", fl / "camera.yaml",
                                            SCRATCH / "runs" / f"{kind}{s}_{seed}", seg_loc if kind == "segmented" else loc,
                                            gt_path=fl / "gt.csv",
                                            seed=seed, progress=False, plots=False)
                    runs.append(m)
                    per.setdefault(s, []).append(m.get("recall10") or 0.0)
            rec = [m.get("recall10") or 0.0 for m in runs]
            conv = [m["convergence_frame"] for m in runs if m.get("convergence_frame") is not None]
            cells += [f"{statistics.mean(rec):.1%}",
                      " / ".join(f"{statistics.mean(v):.0%}" for v in per.values()),
                      f"{statistics.mean(m['recall10_all'] for m in runs):.1%}",
                      f"{statistics.median(conv):g}" if conv else "-",
                      str(sum((m.get("converged_wrong_fraction") or 0) > 0 for m in runs)),
                      str(sum(m.get("convergence_frame") is None for m in runs)),
                      _ellipse_cell([m.get("ellipse95_coverage") for m in runs])]
            if kind == "labels":
                true_cells[(floor, sigma, search)] = cells[:]
        demo = (floor == cfg.localize.sensor.floor and sigma == demo_sigma and search == demo_search
                and rel == demo_rel)
        lines.append(f"| {floor:g}{' (demo)' if demo else ''} | {sigma:g} | {search} | {rel} | {' | '.join(cells)} |")
        print(lines[-1], flush=True)
    lines += ["", f"Whole benchmark: {(time.perf_counter() - t0) / 60:.1f} min."]
    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
