"""SWA-PF speed: one filter step at N = 5,000 / 40,000, K = 1,024 on a 2000 x 1500 map.

Prints, from the same run: the numba step (predict, weight, resample, estimate), the same step with
the plain numpy kernel, and a per-particle reference that follows the published SWA-PF code's
approach (crop the map around each particle by altitude, resize, rotate, compare with the label
frame), timed on a few particles and extrapolated; the map fit time; and the peak memory of a
200-frame flight on a 4000 x 4000 map with 40,000 particles (a separate process that localizes
the flight from files; its VmHWM). Last, the weighting kernel alone against its previous version (one
scalar byte load per sample), interleaved in the same run on the same particles.

    .venv/bin/python benchmarks/swapf_speed.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

from localize.formats import Camera, atomic_write_text  # noqa: E402
from localize.motion import Control  # noqa: E402
from localize.schema import from_dict  # noqa: E402
from localize.swapf.config import LocalizeConfig  # noqa: E402
from localize.swapf.localizer import Localizer  # noqa: E402
from pipelines.synth import make_city, make_flight, render_flight  # noqa: E402

CAM = Camera(512, 512, 60.0)


def reference_step_per_particle(loc: Localizer, states: np.ndarray, labels: np.ndarray) -> float:
    """Seconds per particle of the published approach: per-particle crop + resize + rotate + compare."""
    import cv2

    smap = loc.smap
    mpp = smap.meters_per_pixel
    dist = loc.dmap.dist[:, loc.dmap.pad : loc.dmap.pad + smap.labels.shape[0], loc.dmap.pad : loc.dmap.pad + smap.labels.shape[1]]
    mapped = loc.lut[labels]
    stack = [(mapped == c) for c in range(len(smap.classes))]  # the label stack, one plane per class
    t0 = time.perf_counter()
    for x, y, alt, yaw in states:
        side_m = 2 * alt * np.tan(np.radians(CAM.hfov_deg) / 2)  # crop side scales with altitude
        half = int(np.ceil(side_m * 0.75 / mpp))
        c0, r0 = int(x / mpp) - half, int(y / mpp) - half
        e = 0.0
        rot = cv2.getRotationMatrix2D((half, half), -np.degrees(yaw), 1.0)
        for c in range(len(smap.classes)):
            crop = np.full((2 * half, 2 * half), loc.dmap.cap, np.uint8)
            rs, re_, cs, ce = max(0, r0), min(dist.shape[1], r0 + 2 * half), max(0, c0), min(dist.shape[2], c0 + 2 * half)
            if re_ > rs and ce > cs:
                crop[rs - r0 : re_ - r0, cs - c0 : ce - c0] = dist[c, rs:re_, cs:ce]
            crop = cv2.warpAffine(crop, rot, (2 * half, 2 * half), flags=cv2.INTER_NEAREST, borderValue=loc.dmap.cap)
            inner = int(side_m / mpp / 2)
            view = crop[half - inner : half + inner, half - inner : half + inner]
            view = cv2.resize(view, (CAM.width, CAM.height), interpolation=cv2.INTER_NEAREST)
            e += float(view[stack[c]].sum())
        _ = 1.0 / (e + 1.0) ** 2
    return (time.perf_counter() - t0) / len(states)


def _byte_kernel():
    """The previous numba kernel (one scalar byte load per sample, 64-bit indices), the same-run
    baseline of the current one (32-bit words gathered, the pixel's byte shifted out)."""
    import math

    import numba

    from localize.swapf.distance_map import OFF_MAP

    @numba.njit(parallel=True, fastmath=True, nogil=True)
    def cost(px, py, a, b, u, v, cls, w, flat, Hp, Wp, q, l, floor, oom, reach, out):  # pragma: no cover - jitted
        k = u.shape[0]
        plane = Hp * Wp
        wp = np.uint64(Wp)
        cbase = np.empty(k, np.uint64)
        for j in range(k):
            cbase[j] = np.uint64(cls[j] * plane)
        for i in numba.prange(px.shape[0]):
            acc = numba.float32(0.0)
            pxi, pyi, ai, bi = px[i], py[i], a[i], b[i]
            r = reach * math.sqrt(ai * ai + bi * bi) + 1.0
            if pxi - r >= 0 and pxi + r < Wp and pyi - r >= 0 and pyi + r < Hp:
                for j in range(k):
                    col = pxi + ai * u[j] + bi * v[j]
                    row = pyi + bi * u[j] - ai * v[j]
                    d = flat[cbase[j] + np.uint64(row) * wp + np.uint64(col)]
                    df = numba.float32(d)
                    c = min(df * df * q + df * l, floor)
                    if d == OFF_MAP:
                        c = oom
                    acc += w[j] * c
            else:
                for j in range(k):
                    col = pxi + ai * u[j] + bi * v[j]
                    row = pyi + bi * u[j] - ai * v[j]
                    c = oom
                    if col >= 0 and col < Wp and row >= 0 and row < Hp:
                        d = flat[cls[j] * plane + int(row) * Wp + int(col)]
                        if d != OFF_MAP:
                            df = numba.float32(d)
                            c = min(df * df * q + df * l, floor)
                    acc += w[j] * c
            out[i] = acc

    return cost


def time_kernels(loc: Localizer, obs, reps: int = 15) -> dict:
    """Median ms of the numba kernel's two sample loops ("gather", "split") and of the byte-load kernel
    on the filter's particles, timed in rotation (this machine's speed drifts between minutes); and the
    largest cost difference of this CPU's loop (``kernels.SAMPLE_LOOP``) from the byte-load kernel."""
    from localize.swapf.kernels import SAMPLE_LOOP, _cost_numba, _cost_numba_split, plane_words, pose_terms

    sen = loc.sensor
    states = loc.pf.particles.states
    old = _byte_kernel()
    # the same prepared arguments for the three kernels (pose terms, casts, planes): only the sample
    # loops are timed, and the loops' costs are compared with the byte-load kernel's
    px, py, a, b = pose_terms(states, sen.gsd_per_alt, sen.inv_mpp, sen.dmap.pad, 0)
    u, v = obs.u.astype(np.float32), obs.v.astype(np.float32)
    reach = np.float32(np.sqrt(u.astype(np.float64) ** 2 + v.astype(np.float64) ** 2).max())
    dist = sen.dmap.dist
    f32 = np.float32
    c = sen.curve
    cls, w = obs.cls.astype(np.int64), obs.w.astype(np.float32)
    tail = (f32(c.q), f32(c.l), f32(c.floor), f32(c.oom), reach)
    outs = {n: np.empty(states.shape[0]) for n in ("gather", "split", "byte-load")}
    words = plane_words(dist)
    calls = {
        "byte-load": lambda: old(px, py, a, b, u, v, cls, w, dist.reshape(-1), dist.shape[1], dist.shape[2], *tail,
                                 outs["byte-load"]),
        "gather": lambda: _cost_numba(px, py, a, b, u, v, cls, w, words, dist.shape[1], dist.shape[2], *tail,
                                      outs["gather"]),
        "split": lambda: _cost_numba_split(px, py, a, b, u, v, cls, w, words, dist.shape[1], dist.shape[2], *tail,
                                           outs["split"], words.reshape(-1).view(np.uint8)),
    }
    names = ("gather", "split", "byte-load")
    for n in names:  # compile
        calls[n]()
    times: dict = {n: [] for n in names}
    for i in range(reps):  # rotating which kernel goes first: none always finds the caches warm
        for k in range(3):
            name = names[(i + k) % 3]
            t0 = time.perf_counter()
            calls[name]()
            times[name].append((time.perf_counter() - t0) * 1e3)
    out, res = outs["byte-load"], outs
    med = {n: float(np.median(t)) for n, t in times.items()}
    return {**med, "host": SAMPLE_LOOP, "diff": float(np.abs(res[SAMPLE_LOOP] - out).max())}


def time_steps(loc: Localizer, gt, tel, labels, steps: int, kernel: str) -> tuple[list[float], list[float]]:
    """Per-step times (ms): the filter step alone, and the whole frame (observation, step, probe)."""
    from localize.swapf.kernels import KERNELS

    loc.sensor._kernel = KERNELS[kernel]
    core, frame = [], []
    alt0 = float(tel.alt[0]) if tel.alt is not None else None
    loc.start(labels[0], alt0)
    for k in range(1, steps + 1):
        t0 = time.perf_counter()
        obs = loc.observe(labels[k])
        u = Control(float(tel.vx[k - 1]), float(tel.vy[k - 1]), float(tel.yaw_rate[k - 1]),
                    float(tel.alt[k]) if tel.alt is not None else None)
        t1 = time.perf_counter()
        r = loc.pf.step(u, float(tel.t[k] - tel.t[k - 1]), {"semantic": obs})
        t2 = time.perf_counter()
        if r.estimate.converged:
            loc.probe_margin(r.estimate, obs, loc.rng)
        t3 = time.perf_counter()
        core.append((t2 - t1) * 1e3)
        frame.append((t3 - t0) * 1e3)
    return core, frame


def _vm_hwm_mb() -> float:
    """Peak resident memory of this process (VmHWM). Not ru_maxrss: Linux carries that over fork and
    exec, so a child would report its parent's peak."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def write_memory_flight(folder: Path) -> None:
    """A 200-frame flight on a 4000 x 4000 city, altitude unknown, written in the swapf formats."""
    from localize.formats import write_camera, write_gt, write_label_frame, write_map, write_telemetry
    from pipelines.synth import Renderer

    city = make_city(4000, 4000, mpp=1.0, seed=1, rgb=False)
    gt, tel = make_flight(city.map, 200, seed=1, altitude=(150, 500), camera=CAM, with_alt=False)
    rend = Renderer(city.map, CAM, city.heights, None, city.vehicles)
    write_map(folder / "map.png", city.map)
    for i, f in enumerate(gt.frame):
        write_label_frame(folder / "labels", int(f), rend.labels(gt.poses[i]))
    write_telemetry(folder / "telemetry.csv", tel)
    write_gt(folder / "gt.csv", gt)
    write_camera(folder / "camera.yaml", CAM)


def peak_memory_child(folder: Path) -> None:
    """Child process: localize the written flight with 40,000 particles; prints its peak resident memory (VmHWM)."""
    from localize.swapf.files import localize_from_files

    cfg = from_dict(LocalizeConfig, {"filter": {"n_particles": 40000}})
    t0 = time.perf_counter()
    s = localize_from_files(folder / "map.png", folder / "labels", folder / "telemetry.csv", folder / "camera.yaml",
                            folder / "out", cfg, gt_path=folder / "gt.csv", seed=0, progress=False, plots=False)
    peak_mb = _vm_hwm_mb()
    print(f"PEAK_MB {peak_mb:.0f} SECONDS {time.perf_counter() - t0:.1f} CONVERGED {s['converged_fraction']:.2f} "
          f"RMSE {s.get('rmse_m')}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer steps, no memory run")
    ap.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "swapf_speed.md"))
    args = ap.parse_args()
    if args.memory_child:
        peak_memory_child(Path(args.memory_child))
        return 0
    import numba

    lines = ["# SWA-PF speed\n", f"command: `.venv/bin/python benchmarks/swapf_speed.py{' --quick' if args.quick else ''}`  ",
             f"machine: {describe()}, numba threads {numba.get_num_threads()}, "
             f"load average before the run {os.getloadavg()[0]:.2f} (other jobs share these cores)\n"]
    city = make_city(1500, 2000, mpp=1.0, seed=0, rgb=False)
    steps = 15 if args.quick else 40
    rows = []
    kernel_rows = []
    for n, alt in [(5000, 200.0), (40000, (150, 500))]:
        gt, tel = make_flight(city.map, steps + 1, seed=0, altitude=alt, camera=CAM, with_alt=not isinstance(alt, tuple))
        labels = render_flight(city.map, CAM, gt, heights=city.heights, vehicles=city.vehicles, noise="medium",
                               rng=np.random.default_rng(0))
        cfg = from_dict(LocalizeConfig, {"filter": {"n_particles": n}})
        # JIT warm-up (cached after the first run) on a localizer of its own: the timed numba and numpy
        # localizers below then start from the same generator state, so they step the same particles
        # one whole step with each kernel (the motion model's, the estimate's and the resampler's JIT code
        # too), so neither timed engine pays a first call
        for kern in ("numba", "numpy"):
            time_steps(Localizer(city.map, CAM, cfg, np.random.default_rng(0), has_alt=tel.alt is not None),
                       gt, tel, labels, 1, kern)
        t0 = time.perf_counter()
        loc = Localizer(city.map, CAM, cfg, np.random.default_rng(0), has_alt=tel.alt is not None)
        fit = time.perf_counter() - t0
        core, frame = time_steps(loc, gt, tel, labels, steps, "numba")
        loc_np = Localizer(city.map, CAM, cfg, np.random.default_rng(0), has_alt=tel.alt is not None)
        core_np, _ = time_steps(loc_np, gt, tel, labels, min(steps, 5), "numpy")
        kernel_rows.append((n, time_kernels(loc, loc.observe(labels[steps]))))
        ref_states = loc.pf.particles.states[:20]
        ref = reference_step_per_particle(loc, ref_states, labels[steps])
        ref_step_ms = ref * n * 1e3
        med = float(np.median(core))
        # numpy against numba over the same first steps (the cloud still spread in both)
        same = float(np.median(core[: len(core_np)]))
        rows.append((n, med, float(np.percentile(core, 90)), float(np.median(frame)), float(np.median(core_np)), same,
                     ref_step_ms, fit, loc.dmap.fit_seconds, loc.fit_seconds - loc.dmap.fit_seconds, n * 1.0 / (med / 1e3)))
    n_np = min(steps, 5)
    lines.append(f"| N | step median (ms) | step p90 (ms) | frame median (ms) | numpy step, first {n_np} steps (ms) | numba step, "
                 f"same steps (ms) | per-particle reference step (ms, extrapolated) | ratio ref / numba | ratio numpy / numba "
                 f"(same steps) | setup (s) | distance-map fit (s) | ring-index fit (s) | particles / s |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n, med, p90, fr, npy, same, ref, setup, dfit, rfit, pps in rows:
        lines.append(f"| {n} | {med:.2f} | {p90:.2f} | {fr:.2f} | {npy:.1f} | {same:.2f} | {ref:.0f} | {ref / med:.0f}x | "
                     f"{npy / same:.1f}x | {setup:.2f} | {dfit:.2f} | {rfit:.2f} | {pps / 1e6:.2f} M |")
    lines.append("\nstep = predict + weight (K = 1,024 samples) + resample + estimate, over a 2000 x 1500 synthetic city, "
                 "camera 512 x 512, 60 deg; N = 5,000 at a fixed 200 m with alt in the telemetry, N = 40,000 at 150-500 m "
                 "with altitude unknown. frame = observation sampling + step + the convergence probe. "
                 "The reference is timed on 20 particles and extrapolated to N.")
    lines.append("\nThe weighting kernel alone (numba, the filter's particles after the timed steps, K = 1,024): its two "
                 "sample loops, `gather` (one loop over 32-bit words, which compiles to vector gathers where LLVM emits "
                 "them) and `split` (indices, then scalar byte loads, then costs: two of three passes vectorize without "
                 "gathers), and the earlier byte-load kernel (one scalar byte load per sample, 64-bit indices), timed in "
                 "rotation in this run. The localizer runs this CPU's loop (`kernels.SAMPLE_LOOP`: gather with AVX-512, "
                 "else split):\n")
    lines.append("| N | gather loop (ms) | split loop (ms) | byte-load kernel (ms) | this CPU's loop | its speed-up over the "
                 "other loop | over the byte-load kernel | largest cost difference |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for n, kr in kernel_rows:
        h = kr["host"]
        other = "split" if h == "gather" else "gather"
        lines.append(f"| {n} | {kr['gather']:.2f} | {kr['split']:.2f} | {kr['byte-load']:.2f} | {h} | "
                     f"{kr[other] / kr[h]:.2f}x | {kr['byte-load'] / kr[h]:.2f}x | {kr['diff']:.1e} |")
    if not args.quick:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            write_memory_flight(Path(tmp))
            out = subprocess.run([sys.executable, __file__, "--memory-child", tmp], capture_output=True, text=True, check=True)
        line = [l for l in out.stdout.splitlines() if l.startswith("PEAK_MB")][0].split()
        lines.append(f"\nPeak memory (VmHWM of the whole localizing process: Python, numpy, numba, sklearn, the "
                     f"map, its distance planes and ring index, 40,000 particles, label frames read one at a time) of "
                     f"a 200-frame flight on a 4000 x 4000 map, altitude unknown, `localize_from_files`: **{line[1]} MB** "
                     f"({line[3]} s, converged fraction {line[5]}, RMSE {line[7]} m).")
    # the targets, judged on this run's figures
    checks = []
    for n, med, p90, fr, npy, same, ref, setup, dfit, rfit, pps in rows:
        budget = 5.0 if n == 5000 else 40.0
        checks += [(f"step median at N = {n} <= {budget:g} ms", f"{med:.2f} ms", med <= budget),
                   (f"per-particle reference / numba at N = {n} >= 100x", f"{ref / med:.0f}x", ref / med >= 100),
                   (f"map fit (distance map) at N = {n} <= 0.5 s", f"{dfit:.2f} s", dfit <= 0.5)]
    n5 = [r for r in rows if r[0] == 5000]
    if n5:
        checks.append(("particle evaluations / s at N = 5000 >= 1 M", f"{n5[0][-1] / 1e6:.2f} M", n5[0][-1] >= 1e6))
    if not args.quick:
        checks.append(("peak memory, 200 frames, 4000 x 4000 map, 40,000 particles <= 600 MB", f"{line[1]} MB",
                       float(line[1]) <= 600))
    lines += ["", "| target | this run | |", "|---|---|---|"]
    lines += [f"| {name} | {value} | {'met' if ok else '**missed**'} |" for name, value, ok in checks]
    text = "\n".join(lines) + "\n"
    print(text)
    atomic_write_text(Path(args.out), text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
