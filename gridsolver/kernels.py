"""numba building blocks: WENO/ENO derivatives, segments, coefficients, ghost cells.

The fused stage kernel itself is generated per system structure
(:mod:`gridsolver.codegen`) from these pieces; :mod:`gridsolver.generic` builds the
generic path's passes from them too.

Arrays live in a padded layout (``g`` ghost layers per side of every axis), flat and
C-ordered. A *row* is a line of nodes along the last (contiguous) axis, and a
*segment* a run of consecutive rows that is contiguous in memory. Stencils along
axis ``d`` read ``v[c + m * stride_d]``, contiguous across a segment for every axis,
so the node loops vectorise without gathers.

Floating constants come in through the array ``K`` (built by :func:`constants`) so
that a float32 solve never promotes to float64 inside the hot loops.
"""

from __future__ import annotations

import numba as nb
import numpy as np

SCHEME_CODE = {"first": 0, "eno2": 1, "weno3": 2, "weno5": 3}

# error_model="numpy" drops the zero-division branch that blocks vectorisation;
# "contract" allows fused multiply-adds; "nsz" lets min/max vectorise. No other
# fast-math: NaN checks must keep working on the ground truth.
_JIT = dict(cache=True, error_model="numpy", fastmath={"contract", "nsz"})

#: Jiang-Shu WENO epsilon on divided differences (the value hj_reachability uses).
WENO_EPS = 1e-6

#: Per scheme: the factor between the pair functions' output and the derivative
#: times the spacing (the kernels multiply by ``factor / h``), and the epsilon scale.
DERIVATIVE_SCALE = {"first": 1.0, "eno2": 1.0, "weno3": 0.5, "weno5": 1 / 6}
EPS_SCALE = {"first": 0.0, "eno2": 0.0, "weno3": 1.0, "weno5": 12.0}

#: The kernels' floating constants, in this order in ``K`` (see :func:`constants`).
CONSTANTS = (0.5, 1.0, 3.0, 4.0, 5.0, 6.0, 7.0, 11.0, 13.0)


def constants(dtype) -> np.ndarray:
    """The floating constants of the kernels, in the working precision."""
    return np.array(CONSTANTS, dtype=dtype)


def inverse_eps(scheme: str, spacings) -> np.ndarray:
    """``1 / eps`` per axis for undivided differences (0 where unused)."""
    h = np.asarray(spacings, dtype=np.float64)
    eps = EPS_SCALE[scheme] * WENO_EPS * h**2
    return np.where(eps > 0, 1.0 / np.where(eps > 0, eps, 1.0), 0.0)


@nb.njit(inline="always", **_JIT)
def weno5_pair(a, b, c, d, e, f, ie, one, c3, c4, c5, c6, c7, c11, c13):
    """Left and right WENO5 derivatives at one node from six *undivided* differences.

    ``a..f`` are ``v[j+1] - v[j]`` for ``j = i-3 .. i+2``; both sides share their two
    middle curvature terms. Returns 6x the derivatives times the spacing (the caller
    folds ``1 / (6 h)`` into one multiply). Each smoothness indicator enters as
    ``1 + beta / eps`` (``ie = 1 / eps`` for undivided differences, i.e. the
    textbook ``eps = 1e-6`` on divided ones times ``12 h^2`` for the scaled
    indicators): the weights are unchanged, and the division-free products below
    stay >= 1, so float32 cannot underflow to 0/0 on fine grids. ``cN`` is the
    constant N in the working precision.
    """
    t0 = a - b - b + c
    t1 = b - c - c + d
    t2 = c - d - d + e
    t3 = d - e - e + f
    k1 = c13 * t1 * t1
    k2 = c13 * t2 * t2
    u1 = a - c4 * b + c3 * c
    u2 = b - d
    u3 = c3 * c - c4 * d + e
    w1 = f - c4 * e + c3 * d
    w2 = e - c
    w3 = c3 * d - c4 * c + b
    ls1 = (c13 * t0 * t0 + c3 * u1 * u1) * ie + one
    ls2 = (k1 + c3 * u2 * u2) * ie + one
    ls3 = (k2 + c3 * u3 * u3) * ie + one
    rs1 = (c13 * t3 * t3 + c3 * w1 * w1) * ie + one
    rs2 = (k2 + c3 * w2 * w2) * ie + one
    rs3 = (k1 + c3 * w3 * w3) * ie + one
    ls1 = ls1 * ls1
    ls2 = ls2 * ls2
    ls3 = ls3 * ls3
    rs1 = rs1 * rs1
    rs2 = rs2 * rs2
    rs3 = rs3 * rs3
    # linear weights (0.1, 0.6, 0.3) scaled by 10; divided through by s1 s2 s3
    la1 = ls2 * ls3
    la2 = c6 * ls1 * ls3
    la3 = c3 * ls1 * ls2
    ra1 = rs2 * rs3
    ra2 = c6 * rs1 * rs3
    ra3 = c3 * rs1 * rs2
    lq1 = (a + a) - c7 * b + c11 * c
    lq2 = c5 * c - b + (d + d)
    lq3 = (c + c) + c5 * d - e
    rq1 = (f + f) - c7 * e + c11 * d
    rq2 = c5 * d - e + (c + c)
    rq3 = (d + d) + c5 * c - b
    left = (la1 * lq1 + la2 * lq2 + la3 * lq3) / (la1 + la2 + la3)
    right = (ra1 * rq1 + ra2 * rq2 + ra3 * rq3) / (ra1 + ra2 + ra3)
    return left, right


@nb.njit(inline="always", **_JIT)
def weno3_pair(a, b, c, d, ie, one, c3):
    """Left and right WENO3 derivatives (times 2h) from four undivided differences.

    Smoothness indicators enter as ``1 + beta / eps`` as in :func:`weno5_pair`.
    """
    ls0 = (b - a) * (b - a) * ie + one
    ls1 = (c - b) * (c - b) * ie + one
    rs0 = (c - d) * (c - d) * ie + one
    rs1 = (b - c) * (b - c) * ie + one
    ls0 = ls0 * ls0
    ls1 = ls1 * ls1
    rs0 = rs0 * rs0
    rs1 = rs1 * rs1
    # linear weights (1/3, 2/3) scaled by 3, divided through by s0 s1
    left = (ls1 * (c3 * b - a) + (ls0 + ls0) * (b + c)) / (ls1 + ls0 + ls0)
    right = (rs1 * (c3 * c - d) + (rs0 + rs0) * (c + b)) / (rs1 + rs0 + rs0)
    return left, right


@nb.njit(**_JIT)
def row_derivatives(v, base, s, nk, f, ie, scheme, K, pm, pp):
    """Left (``pm``) and right (``pp``) derivatives along stride ``s`` for ``nk`` nodes.

    ``f`` is ``DERIVATIVE_SCALE[scheme] / h`` and ``ie`` the axis' :func:`inverse_eps`.
    The same pair functions as the generated kernels, so both paths agree to the bit.
    Stencil rows are slices, so the loop index is the only subscript and LLVM vectorises.
    """
    half, one, c3, c4, c5, c6, c7, c11, c13 = K[0], K[1], K[2], K[3], K[4], K[5], K[6], K[7], K[8]
    w = 1 if scheme == 0 else (2 if scheme <= 2 else 3)
    lo = base - w * s
    v0 = v[lo:lo + nk]
    v1 = v[lo + s:lo + s + nk]
    v2 = v[lo + 2 * s:lo + 2 * s + nk]
    if scheme == 0:
        for k in range(nk):
            pm[k] = (v1[k] - v0[k]) * f
            pp[k] = (v2[k] - v1[k]) * f
        return
    v3 = v[lo + 3 * s:lo + 3 * s + nk]
    v4 = v[lo + 4 * s:lo + 4 * s + nk]
    if scheme <= 2:
        for k in range(nk):
            a = v1[k] - v0[k]
            b = v2[k] - v1[k]
            c = v3[k] - v2[k]
            d = v4[k] - v3[k]
            if scheme == 1:
                l1 = b - a
                l2 = c - b
                r2 = d - c
                left = b + half * (l1 if abs(l1) <= abs(l2) else l2)
                right = c - half * (l2 if abs(l2) <= abs(r2) else r2)
            else:
                left, right = weno3_pair(a, b, c, d, ie, one, c3)
            pm[k] = left * f
            pp[k] = right * f
        return
    v5 = v[lo + 5 * s:lo + 5 * s + nk]
    v6 = v[lo + 6 * s:lo + 6 * s + nk]
    for k in range(nk):
        left, right = weno5_pair(v1[k] - v0[k], v2[k] - v1[k], v3[k] - v2[k], v4[k] - v3[k],
                                 v5[k] - v4[k], v6[k] - v5[k], ie, one, c3, c4, c5, c6, c7, c11, c13)
        pm[k] = left * f
        pp[k] = right * f


@nb.njit(**_JIT)
def segment_layout(shape, g, target_len):
    """Rows per segment and segment count.

    A *segment* is a run of consecutive rows (along the second-to-last axis) that
    are contiguous in the padded layout, separated only by the last axis' ghost
    cells. Kernels sweep a segment as one long vector, so per-row overheads are
    paid once per segment.
    """
    nd = shape.shape[0]
    if nd == 1:
        return 1, 1
    n_last = shape[nd - 1] + 2 * g
    rows_per = max(1, min(shape[nd - 2], target_len // n_last))
    count = (shape[nd - 2] + rows_per - 1) // rows_per
    for d in range(nd - 2):
        count *= shape[d]
    return rows_per, count


@nb.njit(**_JIT)
def _segment_start(q, shape, pstr, g, rows_per, idx):
    """Padded index of segment ``q``'s first node, its row count and its length.

    Fills ``idx`` with the multi-index (axes 0..nd-2) of the segment's first row.
    """
    nd = shape.shape[0]
    if nd == 1:
        idx[0] = 0
        return g, 1, shape[0]
    n_seg = (shape[nd - 2] + rows_per - 1) // rows_per
    rem = q // n_seg
    idx[nd - 2] = (q % n_seg) * rows_per
    for d in range(nd - 3, -1, -1):
        idx[d] = rem % shape[d]
        rem //= shape[d]
    base = g
    for d in range(nd - 1):
        base += (idx[d] + g) * pstr[d]
    rows = min(rows_per, shape[nd - 2] - idx[nd - 2])
    n_last = shape[nd - 1]
    return base, rows, (rows - 1) * (n_last + 2 * g) + n_last


@nb.njit(inline="always", **_JIT)
def _first_row(shape, idx):
    """Row number, in the unpadded C order, of the segment whose multi-index is ``idx``."""
    row = 0
    for d in range(shape.shape[0] - 1):
        row = row * shape[d] + idx[d]
    return row


@nb.njit(**_JIT)
def _materialise(cb, cdata, coff, cstr, idx, rows, n_last, g):
    """Copy each compact coefficient's values along the segment into ``cb``."""
    nd = cstr.shape[1]
    pitch = n_last + 2 * g
    for c in range(coff.shape[0]):
        off0 = coff[c]
        for d in range(nd - 1):
            off0 += idx[d] * cstr[c, d]
        step = cstr[c, nd - 2] if nd > 1 else 0
        for jj in range(rows):
            off = off0 + jj * step
            dst = cb[c, jj * pitch:jj * pitch + pitch]
            if cstr[c, nd - 1] == 0:
                dst[:] = cdata[off]
            else:
                src = cdata[off:off + n_last]
                for k in range(n_last):
                    dst[k] = src[k]
                dst[n_last:] = 0  # the ghost gap before the next row


@nb.njit(parallel=True, **_JIT)
def fill_ghosts(v3, n, g, periodic):
    """Ghost layers of one axis of a padded array viewed as (outer, n + 2g, inner).

    Periodic axes wrap; others extrapolate linearly *away from zero* (the slope's
    sign follows the edge value), so no spurious zero level set enters at the edge.
    """
    outer = v3.shape[0]
    inner = v3.shape[2]
    for o in nb.prange(outer):
        if periodic:
            for q in range(g):
                for t in range(inner):
                    v3[o, q, t] = v3[o, q + n, t]
                    v3[o, g + n + q, t] = v3[o, g + q, t]
        else:
            for t in range(inner):
                e = v3[o, g, t]
                slope = abs(v3[o, g + 1, t] - e)
                slope = slope if e > 0 else (-slope if e < 0 else 0 * slope)
                for m in range(1, g + 1):
                    v3[o, g - m, t] = e + m * slope
                e = v3[o, g + n - 1, t]
                slope = abs(v3[o, g + n - 2, t] - e)
                slope = slope if e > 0 else (-slope if e < 0 else 0 * slope)
                for m in range(1, g + 1):
                    v3[o, g + n - 1 + m, t] = e + m * slope
