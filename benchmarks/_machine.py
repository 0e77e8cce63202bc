"""One line that says which machine a benchmark ran on: timings only compare on the same CPU.

The CPU model and whether it computes bfloat16 natively (AMX tiles or AVX512-BF16, which make
``bf16-mixed`` U-Net training 2.1-2.3x faster than fp32 with AVX512-BF16, 3.7-4.1x with AMX, seg_throughput.md) matter as much as the core
count: the records of this project's benchmarks on two 2-core CPU models differ 1.6-2.5x.
"""

from __future__ import annotations

import os
import platform


def _cpuinfo(field: str) -> str | None:
    """The value of the first ``field`` line of /proc/cpuinfo (None off Linux)."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith(field)), None)
    except OSError:
        return None


def cpu_model() -> str:
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def native_bf16() -> bool:
    flags = (_cpuinfo("flags") or "").split()
    return "amx_tile" in flags or "avx512_bf16" in flags


def describe() -> str:
    """e.g. 'Intel(R) Xeon(R) Processor @ 2.00GHz, x86_64, 2 logical CPUs, native bf16: no'."""
    return (f"{cpu_model()}, {platform.machine()}, {os.cpu_count()} logical CPUs, "
            f"native bf16: {'yes' if native_bf16() else 'no'}")


def shown(value: float, decimals: int, *limits: float, scale: float = 1.0) -> str:
    """``value * scale`` with ``decimals`` decimals, or more where rounding would print a target's limit
    (``limits``, unscaled): a verdict decided on the unrounded value must not read '6.0x ... missed'
    against a 6x target."""
    v = value * scale
    for d in range(decimals, decimals + 7):
        s = f"{v:.{d}f}"
        if all(float(s) != round(lim * scale, d) or v == lim * scale for lim in limits):
            return s
    return repr(v)
