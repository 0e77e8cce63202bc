"""Run the benchmarks one after the other (``make bench``); each writes its latest output to
benchmarks/results/. The long training benchmarks (18-110 minutes each on 2 cores) run only with --all,
and their console output also goes to results/NAME.log. A benchmark that reads another's output
(pipeline_segment_map scores seg_dubai_unet's U-Net) runs after it, and is skipped when it failed.

    .venv/bin/python benchmarks/run_all.py [--all] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: a record made by another benchmark's script (with its own arguments)
SCRIPT = {"swapf_accuracy_search": "swapf_accuracy"}

#: name -> (script arguments, long): the arguments of the command each results file cites
BENCHMARKS: dict[str, tuple[list[str], bool]] = {
    "swapf_speed": ([], False),
    "swapf_search_speed": ([], False),
    "swapf_accuracy": (["--seeds", "20", "--frames", "100"], False),
    "swapf_lookalike": ([], False),
    "swapf_start_prior": ([], False),
    # the same script with the track search on, into its own record
    "swapf_accuracy_search": (["--seeds", "20", "--scenes", "fixed200,strong_changed,kidnap,open_land", "--set",
                               "search.enabled=true", "--out", str(HERE / "results" / "swapf_accuracy_search.md")], False),
    "auv_semantic_vs_geometric": (["--runs", "100", "--particles", "500", "--seed", "0"], False),
    "seg_throughput": (["--threads", "1"], False),
    "seg_loss_stride": (["--threads", "1"], False),
    "pipeline_segment_video": (["--frames", "48", "--batch", "4", "--threads", "2", "--repeats", "5"], False),
    "pipeline_segment_map": (["--threads", "2", "--crop", "512", "--stride", "384", "--batch", "2"], False),
    # --fresh: retrains both demo segmenters, as a first `make demo` does (about 9 minutes)
    "pipeline_demo": (["--fresh"], False),
    # the demo's localizer settings on other flights over tile 8 (reads the demo's checkpoints and map)
    "pipeline_demo_heldout": (["--flights", "1", "2", "3", "4", "5", "6", "7", "8", "--seeds", "2", "--floors", "2.5"], False),
    # the demo's UAV segmenter trained again with seeds 1-3 (about 6 minutes each)
    "pipeline_demo_train_seeds": (["--train-seeds", "0", "1", "2", "3"], True),
    # the label-fit warning on the accuracy scenes and on the demo flight's labels of each training seed
    "swapf_label_fit": ([], False),
    "seg_segformer_synth": (["--fresh", "--data", "out/synth-uav-bench1600", "--train-frames", "1600", "stages.0.epochs=30",
                             "loss.dice_weight=0.5", "loss.class_weights=[1.0,1.5,1.0,1.0,1.0,1.0,2.0]",
                             'trainer.max_time="00:02:00:00"', "trainer.val_every_n_epochs=10"], True),
    "seg_dubai_unet": (["--fresh"], True),
}


#: name -> the benchmark whose output it reads: segment-map scores the U-Net that seg_dubai_unet trains;
#: the held-out flights are localized on the demo's map with its checkpoints
NEEDS: dict[str, str] = {"pipeline_segment_map": "seg_dubai_unet", "pipeline_demo_heldout": "pipeline_demo",
                         "swapf_label_fit": "pipeline_demo_train_seeds"}


def ordered(names: list[str]) -> list[str]:
    """``names`` with each benchmark after the one it reads, when both run."""
    out: list[str] = []
    for n in names:
        dep = NEEDS.get(n)
        if dep in names and dep not in out:
            out.append(dep)
        if n not in out:
            out.append(n)
    return out


def run_one(name: str, extra: list[str], long: bool) -> int:
    """Run one benchmark; a long one's output also goes to results/NAME.log (its notes cite it)."""
    cmd = [sys.executable, str(HERE / f"{SCRIPT.get(name, name)}.py"), *extra]
    if not long:
        return subprocess.run(cmd).returncode
    log = HERE / "results" / f"{name}.log"
    part = log.with_suffix(".log.part")
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1) as proc, \
            open(part, "w") as f:
        for line in proc.stdout:
            sys.stdout.write(line)
            f.write(line)
    part.replace(log)
    return proc.returncode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--all", action="store_true", help="also the long training benchmarks")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), help="run only these")
    args = ap.parse_args()
    names = ordered(args.only or [n for n, (_, long) in BENCHMARKS.items() if args.all or not long])
    failed = []
    for name in names:
        extra, long = BENCHMARKS[name]
        if NEEDS.get(name) in failed:
            print(f"== {name}: skipped, {NEEDS[name]} failed (its checkpoint may be missing or half-trained)", flush=True)
            failed.append(name)
            continue
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        rc = run_one(name, extra, long)
        print(f"== {name}: exit {rc} in {time.perf_counter() - t0:.0f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print(f"failed: {failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
