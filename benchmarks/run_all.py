"""Run the benchmarks one after the other (``make bench``); each writes its latest output to
benchmarks/results/. The long training benchmarks (about an hour each on 2 cores) run only with --all.

    .venv/bin/python benchmarks/run_all.py [--all] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: name -> (script arguments, long)
BENCHMARKS: dict[str, tuple[list[str], bool]] = {
    "swapf_speed": ([], False),
    "swapf_accuracy": ([], False),
    "auv_semantic_vs_geometric": ([], False),
    "seg_throughput": ([], False),
    "pipeline_segment_video": ([], False),
    "pipeline_segment_map": ([], False),
    "pipeline_demo": ([], False),
    "seg_segformer_synth": ([], True),
    "seg_dubai_unet": ([], True),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--all", action="store_true", help="also the long training benchmarks")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), help="run only these")
    args = ap.parse_args()
    names = args.only or [n for n, (_, long) in BENCHMARKS.items() if args.all or not long]
    failed = []
    for name in names:
        extra, _ = BENCHMARKS[name]
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run([sys.executable, str(HERE / f"{name}.py"), *extra]).returncode
        print(f"== {name}: exit {rc} in {time.perf_counter() - t0:.0f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print(f"failed: {failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
