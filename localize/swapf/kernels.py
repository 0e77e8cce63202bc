"""The SWA-PF hot loop: per particle, the weighted semantic cost of K projected samples.

cost_i = sum_k w_k * f(D[c_k, row_ik, col_ik])

where (row, col) is the map pixel that sample k's body offset (u, v) lands on from particle i's
pose (nearest pixel, README conventions) in the padded distance planes ``D``, and f turns a capped
pixel distance d into a per-sample cost:

    f(d) = min(q d^2 + l d, floor) for d != OFF_MAP,   f(OFF_MAP) = out-of-map cost

(:class:`CostCurve`; both likelihoods are such a curve, see :mod:`localize.swapf.sensor`). With a
:class:`Reverse` term each sample also costs beta * min(q_i R[k, m_ik], floor), m_ik the map class
at the sample's ground point (read from the padded label plane), R the frame's squared distance from
the sample to its nearest pixel of that class and q_i = q (alt_i gsd_per_alt)^2 (off the map: beta x
the out-of-map cost; on an unknown map pixel: 0): the map is checked against the frame as well as the
frame against the map. The curve
is evaluated in registers rather than looked up in a table: one memory access per sample. Two
implementations of the same arithmetic: numba (parallel over particles, cached JIT; float32 sums) and
plain numpy (chunked; float64 sums, so the two differ by about 1e-7 relative), which the tests
compare. numba's fastmath may fuse a multiply-add, so a sample that falls on a pixel boundary can land
on the neighbouring pixel: the two agree to rounding per particle, not bit for bit. The numba one reads the uint8 planes as 32-bit words
with 32-bit index arithmetic, so that its sample loop compiles to vector gathers (there is no byte
gather), and shifts each sample's byte out of its word. Where LLVM emits no gathers (it judges them
slow on AVX2 CPUs such as AMD's: the loop then runs scalar), a split loop is used instead
(:data:`SAMPLE_LOOP`): indices, then scalar byte loads, then costs, two of the three passes vectorized.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from localize.swapf.distance_map import OFF_MAP

try:  # numba is a hard dependency; keep numpy usable where its JIT is unavailable
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


class CostCurve(NamedTuple):
    """f(d) = min(q d^2 + l d, floor) for a capped pixel distance d; ``oom`` for OFF_MAP."""

    q: float
    l: float
    floor: float
    oom: float

    @classmethod
    def gaussian(cls, q: float, floor: float, cap: int, oom: "float | None" = None) -> "CostCurve":
        """The gaussian likelihood's curve; ``oom`` None = the most a sample on the map can cost, min(q cap^2,
        floor): a sample off the map is as bad as the worst miss on it, never worse (with a fine map or a broad
        sigma the capped distance may not reach the floor, and a true pose near the edge would rank below
        every pose on the map)."""
        return cls(q, 0.0, floor, min(q * cap * cap, floor) if oom is None else oom)

    def __call__(self, d: np.ndarray) -> np.ndarray:
        """The curve on uint8 distances, float32 (the kernels' arithmetic)."""
        f32 = np.float32
        df = np.asarray(d).astype(f32)
        c = np.minimum(df * df * f32(self.q) + df * f32(self.l), f32(self.floor))
        return np.where(np.asarray(d) == OFF_MAP, f32(self.oom), c).astype(f32)


class Reverse(NamedTuple):
    """The reverse (map -> frame) term: ``labels`` (Hp, Wp) uint8 padded label plane (OFF_MAP = no
    class), ``rev2`` (K, C) float32 squared UAV-pixel distances, ``q`` = 1 / (2 sigma^2) in m^-2,
    ``floor`` its per-sample cap and ``beta`` its weight."""

    labels: np.ndarray
    rev2: np.ndarray
    q: float
    floor: float
    beta: float


def _rev_q(states: np.ndarray, gsd_per_alt: float, rev: Reverse) -> np.ndarray:
    """Per particle q (metres per UAV pixel)^2, float32."""
    g = states[:, 2] * gsd_per_alt
    return (rev.q * g * g).astype(np.float32)


def pose_terms(states: np.ndarray, gsd_per_alt: float, inv_mpp: float, pad: int, yaw_bins: int):
    """Per particle (float32): padded-plane position (map pixels) and the body->pixel entries a, b.

    col = px + a u + b v,  row = py + b u - a v,  pixel index = floor(col), floor(row).
    """
    x, y, alt, yaw = states[:, 0], states[:, 1], states[:, 2], states[:, 3]
    if yaw_bins > 0:
        # the nearest bin centre, halves up, after wrapping: np.round's halves-to-even put yaw +pi and -pi
        # (one heading) in bins apart with an odd number of bins
        step = 2 * np.pi / yaw_bins
        yaw = np.floor(((yaw + np.pi) % (2 * np.pi) - np.pi) / step + 0.5) * step
    s = alt * (gsd_per_alt * inv_mpp)  # map pixels per UAV pixel
    f32 = np.float32
    # pixel centre (c + 0.5) mpp = X  ->  nearest pixel c = floor(X / mpp); padded: + pad
    return (
        (x * inv_mpp + pad).astype(f32),
        (y * inv_mpp + pad).astype(f32),
        (s * np.cos(yaw)).astype(f32),
        (s * np.sin(yaw)).astype(f32),
    )


def cost_numpy(states, u, v, cls, w, dist, curve: CostCurve, gsd_per_alt, inv_mpp, pad, yaw_bins=0, chunk=1024,
               rev: Reverse | None = None):
    """Plain numpy reference: (N,) float64 costs. Memory is bounded by ``chunk`` x K."""
    n = states.shape[0]
    C, Hp, Wp = dist.shape
    px, py, a, b = pose_terms(states, gsd_per_alt, inv_mpp, pad, yaw_bins)
    flat = dist.reshape(-1)
    u = np.asarray(u, np.float32)
    v = np.asarray(v, np.float32)
    base = cls.astype(np.int64) * (Hp * Wp)
    w = np.asarray(w, np.float32)
    qr = _rev_q(states, gsd_per_alt, rev) if rev is not None else None
    out = np.empty(n)
    for s0 in range(0, n, chunk):
        sl = slice(s0, min(n, s0 + chunk))
        col = px[sl, None] + a[sl, None] * u[None] + b[sl, None] * v[None]
        row = py[sl, None] + b[sl, None] * u[None] - a[sl, None] * v[None]
        inside = (col >= 0) & (col < Wp) & (row >= 0) & (row < Hp)
        ci = np.where(inside, col, 0).astype(np.int64)
        ri = np.where(inside, row, 0).astype(np.int64)
        d = np.where(inside, flat[base[None] + ri * Wp + ci], np.uint8(OFF_MAP))
        c = curve(d)
        if rev is not None:
            lab = np.where(inside, rev.labels.reshape(-1)[ri * Wp + ci], np.uint8(OFF_MAP)).astype(np.int64)
            ok = lab < C
            r2 = rev.rev2[np.arange(u.size)[None], np.where(ok, lab, 0)]
            cr = np.minimum(r2 * qr[sl, None], np.float32(rev.floor))
            cr = np.where(ok, cr, np.where(lab == OFF_MAP, np.float32(curve.oom), np.float32(0.0))).astype(np.float32)
            c = c + np.float32(rev.beta) * cr
        out[sl] = (c * w[None]).sum(axis=1, dtype=np.float64)
    return out


def plane_words(dist: np.ndarray) -> np.ndarray:
    """The distance planes as 32-bit words, four pixels of a row per word: (C, Hp, Wp / 4) uint32.

    The numba kernel gathers words (AVX-512 / AVX2 gathers have no byte form) and shifts the
    pixel's byte out. Rows must be a whole number of words: :meth:`DistanceMap.fit` rounds the
    padded width up to a multiple of 4; any other array gets its rows widened with ``OFF_MAP``.
    """
    C, Hp, Wp = dist.shape
    if Wp % 4 or not dist.flags.c_contiguous:
        wide = np.full((C, Hp, -(-Wp // 4) * 4), OFF_MAP, np.uint8)
        wide[:, :, :Wp] = dist
        dist = wide
    if dist.size // 4 >= 2**31:
        raise ValueError(f"distance planes of {dist.size} bytes exceed the kernel's 8 GiB (signed 32-bit word index)")
    return dist.reshape(-1).view(np.uint32).reshape(C, Hp, -1)


if HAVE_NUMBA:

    @numba.njit(fastmath=True, cache=True, nogil=True, inline="always")
    def _edge_cost(pxi, pyi, ai, bi, u, v, cls, w, words, Hp, Wp, q, l, floor, oom):  # pragma: no cover - jitted
        """One particle's cost when its footprint may leave the padded planes: bounds-checked per sample."""
        acc = numba.float32(0.0)
        for j in range(u.shape[0]):
            col = pxi + ai * u[j] + bi * v[j]
            row = pyi + bi * u[j] - ai * v[j]
            c = oom
            if col >= 0 and col < Wp and row >= 0 and row < Hp:
                ci = int(col)
                word = words[cls[j], int(row), ci >> 2]
                d = (word >> ((ci & 3) << 3)) & 0xFF
                if d != OFF_MAP:
                    df = numba.float32(d)
                    c = min(df * df * q + df * l, floor)
            acc += w[j] * c
        return acc

    @numba.njit(parallel=True, fastmath=True, cache=True, nogil=True)
    def _cost_numba(px, py, a, b, u, v, cls, w, words, Hp, Wp, q, l, floor, oom, reach, out):  # pragma: no cover - jitted
        n = px.shape[0]
        k = u.shape[0]
        wq = words.shape[2]
        flat = words.reshape(-1)
        # 32-bit word arithmetic in the fast path: the loop then vectorizes into gathers; the
        # per-sample class offsets are precomputed
        wq32 = np.int32(wq)
        cbase = np.empty(k, np.int32)
        for j in range(k):
            cbase[j] = np.int32(cls[j] * Hp * wq)
        for i in numba.prange(n):
            acc = numba.float32(0.0)
            pxi = px[i]
            pyi = py[i]
            ai = a[i]
            bi = b[i]
            r = reach * math.sqrt(ai * ai + bi * bi) + 1.0
            if pxi - r >= 0 and pxi + r < Wp and pyi - r >= 0 and pyi + r < Hp:
                # the whole footprint lies in the padded planes: no per-sample bounds check, and
                # col, row >= 0, so truncation is the floor
                for j in range(k):
                    col = np.int32(pxi + ai * u[j] + bi * v[j])
                    row = np.int32(pyi + bi * u[j] - ai * v[j])
                    # the mask proves the index non-negative: no wraparound code, 32-bit gathers
                    word = flat[np.int32(cbase[j] + row * wq32 + (col >> np.int32(2))) & np.int32(0x7FFFFFFF)]
                    d = np.int32(word >> np.uint32((col & np.int32(3)) << np.int32(3))) & np.int32(0xFF)
                    df = numba.float32(d)
                    c = min(df * df * q + df * l, floor)
                    c = oom if d == OFF_MAP else c
                    acc += w[j] * c
            else:
                acc = _edge_cost(pxi, pyi, ai, bi, u, v, cls, w, words, Hp, Wp, q, l, floor, oom)
            out[i] = acc



    @numba.njit(parallel=True, fastmath=True, cache=True, nogil=True)
    def _cost_numba_split(px, py, a, b, u, v, cls, w, words, Hp, Wp, q, l, floor, oom, reach, out,
                          planes):  # pragma: no cover - jitted
        """:func:`_cost_numba` with the fast path's sample loop split in three: indices (vector), byte
        loads from ``planes`` (the same planes as bytes, rows ``4 words.shape[2]`` long; scalar), costs
        (vector). Where LLVM will not emit gathers (AVX2 CPUs such as AMD's) the one-loop form compiles
        to scalar code; split, two of the three passes still vectorize."""
        n = px.shape[0]
        k = u.shape[0]
        wb32 = np.int32(4 * words.shape[2])
        cbase = np.empty(k, np.int32)
        for j in range(k):
            cbase[j] = np.int32(cls[j] * Hp * 4 * words.shape[2])
        chunk = 64  # particles per task: the scratch buffers are allocated once per task
        for t in numba.prange((n + chunk - 1) // chunk):
            idx = np.empty(k, np.int32)
            dd = np.empty(k, np.uint8)
            for i in range(t * chunk, min(n, t * chunk + chunk)):
                acc = numba.float32(0.0)
                pxi = px[i]
                pyi = py[i]
                ai = a[i]
                bi = b[i]
                r = reach * math.sqrt(ai * ai + bi * bi) + 1.0
                if pxi - r >= 0 and pxi + r < Wp and pyi - r >= 0 and pyi + r < Hp:
                    for j in range(k):
                        col = np.int32(pxi + ai * u[j] + bi * v[j])
                        row = np.int32(pyi + bi * u[j] - ai * v[j])
                        idx[j] = np.int32(cbase[j] + row * wb32 + col) & np.int32(0x7FFFFFFF)
                    for j in range(k):
                        dd[j] = planes[idx[j]]
                    for j in range(k):
                        d = np.int32(dd[j])
                        df = numba.float32(d)
                        c = min(df * df * q + df * l, floor)
                        c = oom if d == OFF_MAP else c
                        acc += w[j] * c
                else:
                    acc = _edge_cost(pxi, pyi, ai, bi, u, v, cls, w, words, Hp, Wp, q, l, floor, oom)
                out[i] = acc

    # the reverse term in its own kernel: the default path keeps its tight loop (one gather per sample)
    @numba.njit(parallel=True, fastmath=True, cache=True, nogil=True)
    def _cost_numba_rev(px, py, a, b, u, v, cls, w, words, Hp, Wp, q, l, floor, oom, reach, out,
                        lwords, rev2, qr, rfloor, beta):  # pragma: no cover - jitted
        n = px.shape[0]
        k = u.shape[0]
        wq = words.shape[2]
        flat = words.reshape(-1)
        lflat = lwords.reshape(-1)
        C = rev2.shape[1]
        # 32-bit word arithmetic in the fast path: the loop then vectorizes into gathers; the
        # per-sample class offsets are precomputed
        wq32 = np.int32(wq)
        cbase = np.empty(k, np.int32)
        for j in range(k):
            cbase[j] = np.int32(cls[j] * Hp * wq)
        for i in numba.prange(n):
            acc = numba.float32(0.0)
            pxi = px[i]
            pyi = py[i]
            ai = a[i]
            bi = b[i]
            qi = qr[i]
            r = reach * math.sqrt(ai * ai + bi * bi) + 1.0
            if pxi - r >= 0 and pxi + r < Wp and pyi - r >= 0 and pyi + r < Hp:
                # the whole footprint lies in the padded planes: no per-sample bounds check, and
                # col, row >= 0, so truncation is the floor
                for j in range(k):
                    col = np.int32(pxi + ai * u[j] + bi * v[j])
                    row = np.int32(pyi + bi * u[j] - ai * v[j])
                    # the mask proves the index non-negative: no wraparound code, 32-bit gathers
                    pix = np.int32(row * wq32 + (col >> np.int32(2)))
                    shift = np.uint32((col & np.int32(3)) << np.int32(3))
                    word = flat[np.int32(cbase[j] + pix) & np.int32(0x7FFFFFFF)]
                    d = np.int32(word >> shift) & np.int32(0xFF)
                    df = numba.float32(d)
                    c = min(df * df * q + df * l, floor)
                    c = oom if d == OFF_MAP else c
                    lab = np.int32(lflat[pix & np.int32(0x7FFFFFFF)] >> shift) & np.int32(0xFF)
                    if lab < C:
                        c += beta * min(rev2[j, lab] * qi, rfloor)
                    elif lab == OFF_MAP:
                        c += beta * oom
                    acc += w[j] * c
            else:
                for j in range(k):
                    col = pxi + ai * u[j] + bi * v[j]
                    row = pyi + bi * u[j] - ai * v[j]
                    c = oom * (1 + beta)
                    if col >= 0 and col < Wp and row >= 0 and row < Hp:
                        ci = int(col)
                        sh = (ci & 3) << 3
                        word = words[cls[j], int(row), ci >> 2]
                        d = (word >> sh) & 0xFF
                        c = oom
                        if d != OFF_MAP:
                            df = numba.float32(d)
                            c = min(df * df * q + df * l, floor)
                        lab = (lwords[int(row), ci >> 2] >> sh) & 0xFF
                        if lab < C:
                            c += beta * min(rev2[j, lab] * qi, rfloor)
                        elif lab == OFF_MAP:
                            c += beta * oom
                    acc += w[j] * c
            out[i] = acc


def _host_gathers() -> bool:
    """Whether LLVM vectorizes the sample loop into gathers on this CPU: AVX-512 (measured on a Xeon).
    On an AVX2 AMD EPYC it emitted none and the split loop ran 2.2-2.3x faster (swapf_speed.md)."""
    try:
        import llvmlite.binding as llvm

        return bool(llvm.get_host_cpu_features().get("avx512f", False))
    except Exception:  # pragma: no cover - feature query unavailable
        return True


#: the numba kernel's sample loop on this CPU: "gather" (one loop, vector gathers) or "split"
SAMPLE_LOOP = "gather" if _host_gathers() else "split"


def cost_numba(states, u, v, cls, w, dist, curve: CostCurve, gsd_per_alt, inv_mpp, pad, yaw_bins=0,
               rev: Reverse | None = None, loop: str | None = None):
    """numba version of :func:`cost_numpy` (same arguments and arithmetic). ``loop``: the sample loop's
    form without the reverse term, "gather" or "split" (None = this CPU's :data:`SAMPLE_LOOP`); both give
    the same costs up to float rounding."""
    if not HAVE_NUMBA:  # pragma: no cover
        return cost_numpy(states, u, v, cls, w, dist, curve, gsd_per_alt, inv_mpp, pad, yaw_bins, rev=rev)
    px, py, a, b = pose_terms(states, gsd_per_alt, inv_mpp, pad, yaw_bins)
    u = np.ascontiguousarray(u, np.float32)
    v = np.ascontiguousarray(v, np.float32)
    reach = float(np.sqrt(u.astype(np.float64) ** 2 + v.astype(np.float64) ** 2).max()) if u.size else 0.0
    out = np.empty(states.shape[0])
    f32 = np.float32
    common = (px, py, a, b, u, v, np.ascontiguousarray(cls, np.int64), np.ascontiguousarray(w, np.float32),
              plane_words(dist), dist.shape[1], dist.shape[2], f32(curve.q), f32(curve.l), f32(curve.floor),
              f32(curve.oom), f32(reach), out)
    if rev is None:
        loop = loop or SAMPLE_LOOP
        if loop not in ("gather", "split"):
            raise ValueError(f"loop: got {loop!r}, expected 'gather' or 'split'")
        words = common[8]
        if loop == "gather" or words.size * 4 >= 2**31:  # the split loop indexes bytes with 32 bits
            _cost_numba(*common)
        else:
            _cost_numba_split(*common, words.reshape(-1).view(np.uint8))
        return out
    if rev.labels.shape != dist.shape[1:]:
        raise ValueError(f"label plane {rev.labels.shape} does not match the distance planes {dist.shape[1:]}")
    lw = plane_words(rev.labels[None])[0]
    _cost_numba_rev(*common, lw, np.ascontiguousarray(rev.rev2, np.float32), _rev_q(states, gsd_per_alt, rev),
                    f32(rev.floor), f32(rev.beta))
    return out


KERNELS = {"numba": cost_numba, "numpy": cost_numpy}
