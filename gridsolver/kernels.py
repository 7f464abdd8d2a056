"""numba kernels: upwind derivatives, the fused Lax-Friedrichs stage and ghost cells.

Arrays live in a padded layout (``g`` ghost layers per side of every axis), flat and
C-ordered. A *row* is a line of nodes along the last (contiguous) axis; kernels
loop over rows in parallel and, within a row, run short loops over the nodes that
LLVM vectorises. Stencils along axis ``d`` read ``v[c + m * stride_d]``, which is
contiguous across the row for every axis, so no gather is needed.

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

#: Jiang-Shu WENO epsilon (the value hj_reachability uses).
WENO_EPS = 1e-6

# Indices into K.
_HALF, _EPS, _THIRD, _TWO_THIRDS, _SEVEN_SIXTHS, _ELEVEN_SIXTHS, _SIXTH, _FIVE_SIXTHS = range(8)
_THIRTEEN_TWELFTHS, _QUARTER, _W1, _W2, _W3, _THREE, _FOUR = range(8, 15)
_FIVE, _SIX, _SEVEN, _ELEVEN, _THIRTEEN = range(15, 20)

#: Per scheme: the factor between the pair functions' output and the derivative
#: times the spacing (the kernels multiply by ``factor / h``), and the epsilon scale.
DERIVATIVE_SCALE = {"first": 1.0, "eno2": 1.0, "weno3": 0.5, "weno5": 1 / 6}
EPS_SCALE = {"first": 0.0, "eno2": 0.0, "weno3": 1.0, "weno5": 12.0}


def constants(dtype) -> np.ndarray:
    """The floating constants of the kernels, in the working precision."""
    return np.array(
        [0.5, WENO_EPS, 1 / 3, 2 / 3, 7 / 6, 11 / 6, 1 / 6, 5 / 6, 13 / 12, 0.25,
         0.1, 0.6, 0.3, 3.0, 4.0, 5.0, 6.0, 7.0, 11.0, 13.0],
        dtype=dtype,
    )


@nb.njit(inline="always", **_JIT)
def _weno5(v1, v2, v3, v4, v5, K):
    """Jiang-Shu WENO5 one-sided derivative from five consecutive differences."""
    q1 = K[_THIRD] * v1 - K[_SEVEN_SIXTHS] * v2 + K[_ELEVEN_SIXTHS] * v3
    q2 = -K[_SIXTH] * v2 + K[_FIVE_SIXTHS] * v3 + K[_THIRD] * v4
    q3 = K[_THIRD] * v3 + K[_FIVE_SIXTHS] * v4 - K[_SIXTH] * v5
    t1 = v1 - v2 - v2 + v3
    t2 = v2 - v3 - v3 + v4
    t3 = v3 - v4 - v4 + v5
    u1 = v1 - K[_FOUR] * v2 + K[_THREE] * v3
    u2 = v2 - v4
    u3 = K[_THREE] * v3 - K[_FOUR] * v4 + v5
    s1 = K[_THIRTEEN_TWELFTHS] * t1 * t1 + K[_QUARTER] * u1 * u1 + K[_EPS]
    s2 = K[_THIRTEEN_TWELFTHS] * t2 * t2 + K[_QUARTER] * u2 * u2 + K[_EPS]
    s3 = K[_THIRTEEN_TWELFTHS] * t3 * t3 + K[_QUARTER] * u3 * u3 + K[_EPS]
    s1 = s1 * s1
    s2 = s2 * s2
    s3 = s3 * s3
    # weights c_k / s_k, normalised; multiplied through by s1 s2 s3 to need one division
    a1 = K[_W1] * s2 * s3
    a2 = K[_W2] * s1 * s3
    a3 = K[_W3] * s1 * s2
    return (a1 * q1 + a2 * q2 + a3 * q3) / (a1 + a2 + a3)


@nb.njit(inline="always", **_JIT)
def _weno3(a, b, c, K):
    """WENO3 one-sided derivative from three consecutive differences (a, b, c)."""
    q0 = K[_HALF] * (K[_THREE] * b - a)
    q1 = K[_HALF] * (b + c)
    s0 = (b - a) * (b - a) + K[_EPS]
    s1 = (c - b) * (c - b) + K[_EPS]
    s0 = s0 * s0
    s1 = s1 * s1
    w0 = K[_THIRD] * s1
    w1 = K[_TWO_THIRDS] * s0
    return (w0 * q0 + w1 * q1) / (w0 + w1)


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
def row_derivatives(v, base, s, nk, inv_h, scheme, K, pm, pp):
    """Left (``pm``) and right (``pp``) derivatives along stride ``s`` for one row.

    The stencil's shifted rows are taken as slices so that the loop index is the
    only subscript: numba then drops its negative-index handling and LLVM vectorises.
    """
    if scheme == 0:
        a2 = v[base - s:base - s + nk]
        a3 = v[base:base + nk]
        a4 = v[base + s:base + s + nk]
        for k in range(nk):
            pm[k] = (a3[k] - a2[k]) * inv_h
            pp[k] = (a4[k] - a3[k]) * inv_h
        return
    if scheme <= 2:
        a1 = v[base - 2 * s:base - 2 * s + nk]
        a2 = v[base - s:base - s + nk]
        a3 = v[base:base + nk]
        a4 = v[base + s:base + s + nk]
        a5 = v[base + 2 * s:base + 2 * s + nk]
        half = K[_HALF]
        if scheme == 1:
            for k in range(nk):
                a = (a2[k] - a1[k]) * inv_h
                b = (a3[k] - a2[k]) * inv_h
                c = (a4[k] - a3[k]) * inv_h
                d = (a5[k] - a4[k]) * inv_h
                l1 = b - a
                l2 = c - b
                r2 = d - c
                pm[k] = b + half * (l1 if abs(l1) <= abs(l2) else l2)
                pp[k] = c - half * (l2 if abs(l2) <= abs(r2) else r2)
        else:
            for k in range(nk):
                a = (a2[k] - a1[k]) * inv_h
                b = (a3[k] - a2[k]) * inv_h
                c = (a4[k] - a3[k]) * inv_h
                d = (a5[k] - a4[k]) * inv_h
                pm[k] = _weno3(a, b, c, K)
                pp[k] = _weno3(d, c, b, K)
        return
    a0 = v[base - 3 * s:base - 3 * s + nk]
    a1 = v[base - 2 * s:base - 2 * s + nk]
    a2 = v[base - s:base - s + nk]
    a3 = v[base:base + nk]
    a4 = v[base + s:base + s + nk]
    a5 = v[base + 2 * s:base + 2 * s + nk]
    a6 = v[base + 3 * s:base + 3 * s + nk]
    for k in range(nk):
        dm3 = (a1[k] - a0[k]) * inv_h
        dm2 = (a2[k] - a1[k]) * inv_h
        dm1 = (a3[k] - a2[k]) * inv_h
        d0 = (a4[k] - a3[k]) * inv_h
        dp1 = (a5[k] - a4[k]) * inv_h
        dp2 = (a6[k] - a5[k]) * inv_h
        pm[k] = _weno5(dm3, dm2, dm1, d0, dp1, K)
        pp[k] = _weno5(dp2, dp1, d0, dm1, dm2, K)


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


@nb.njit(**_JIT)
def _inputs(ids, par, sgn, pbar, half, cb, H, sw, sr, ulo, uhi, alpha, ahi, alo, local, nk):
    """Add one player's optimal term to ``H`` and its share of the dissipation bound.

    ``par`` rows are (centre, radius, magnitude) per input; ``sgn`` is +1 for a
    maximising player and -1 for a minimising one.
    """
    nd = ids.shape[0]
    for j in range(ids.shape[1]):
        for k in range(nk):
            sw[k] = 0
        for i in range(nd):
            gid = ids[i, j]
            if gid >= 0:
                for k in range(nk):
                    sw[k] += cb[gid, k] * pbar[i, k]
        m, r, a = par[0, j], par[1, j], par[2, j]
        signed_r = sgn * r
        for k in range(nk):
            H[k] += m * sw[k] + signed_r * abs(sw[k])
        if not local:
            for i in range(nd):
                gid = ids[i, j]
                if gid >= 0:
                    for k in range(nk):
                        alpha[i, k] += abs(cb[gid, k]) * a
            continue
        # Local bound: the switching function's range over the node's costate box
        # decides whether this input is pinned to one extreme or may take either.
        for k in range(nk):
            sr[k] = 0
        for i in range(nd):
            gid = ids[i, j]
            if gid >= 0:
                for k in range(nk):
                    sr[k] += abs(cb[gid, k]) * abs(half[i, k])
        lo, hi = m - r, m + r
        up = hi if sgn > 0 else lo  # played when the switching function is > 0
        dn = lo if sgn > 0 else hi
        for k in range(nk):
            ulo[k] = up if sw[k] - sr[k] > 0 else (dn if sw[k] + sr[k] < 0 else lo)
        for k in range(nk):
            uhi[k] = up if sw[k] - sr[k] > 0 else (dn if sw[k] + sr[k] < 0 else hi)
        for i in range(nd):
            gid = ids[i, j]
            if gid >= 0:
                for k in range(nk):
                    ahi[i, k] += max(cb[gid, k] * ulo[k], cb[gid, k] * uhi[k])
                for k in range(nk):
                    alo[i, k] += min(cb[gid, k] * ulo[k], cb[gid, k] * uhi[k])


@nb.njit(parallel=True, **_JIT)
def affine_stage(vin, vbase, out, a_base, b_new, dt, shape, pstr, g, inv_h, scheme, K,
                 cdata, coff, cstr, f0_id, gu_id, gd_id, u_par, d_par, sgn, local,
                 clamp, l_id, g_id, rows_per, n_segments, nchunks):
    """One TVD-RK stage for a control-affine system, fused end to end.

    ``out = a_base * vbase + b_new * (vin + dt * Hhat(vin))`` where ``Hhat = H(x,
    (p- + p+)/2) + sum_i alpha_i (p+_i - p-_i)/2`` is the Lax-Friedrichs numerical
    Hamiltonian of ``dV/dtau = H`` (time-to-go). ``clamp`` 1 applies ``min(., l)``
    (BRT), 2 applies ``max(min(., l), g)`` (BRAT), 0 nothing (BRS). Segments also
    write the last axis' ghost gaps between their rows; ``fill_ghosts`` rewrites them.
    """
    nd = shape.shape[0]
    n_last = shape[nd - 1]
    L = (rows_per - 1) * (n_last + 2 * g) + n_last
    ncoef = coff.shape[0]
    per = (n_segments + nchunks - 1) // nchunks
    half_k = K[_HALF]
    for ch in nb.prange(nchunks):
        pbar = np.empty((nd, L), vin.dtype)
        half = np.empty((nd, L), vin.dtype)
        alpha = np.empty((nd, L), vin.dtype)
        ahi = np.empty((nd, L), vin.dtype)
        alo = np.empty((nd, L), vin.dtype)
        cb = np.zeros((max(ncoef, 1), L + 2 * g), vin.dtype)
        H = np.empty(L, vin.dtype)
        sw = np.empty(L, vin.dtype)
        sr = np.empty(L, vin.dtype)
        ulo = np.empty(L, vin.dtype)
        uhi = np.empty(L, vin.dtype)
        idx = np.zeros(max(nd - 1, 1), np.int64)
        for q in range(ch * per, min(n_segments, ch * per + per)):
            base, rows, nk = _segment_start(q, shape, pstr, g, rows_per, idx)
            _materialise(cb, cdata, coff, cstr, idx, rows, n_last, g)
            for d in range(nd):
                row_derivatives(vin, base, pstr[d], nk, inv_h[d], scheme, K, pbar[d], half[d])
                for k in range(nk):
                    left = pbar[d, k]
                    right = half[d, k]
                    pbar[d, k] = half_k * (left + right)
                    half[d, k] = half_k * (right - left)
            # Loops below keep to one or two stores each: with more, LLVM's runtime
            # alias checks give up and the loop runs scalar (5x slower).
            for k in range(nk):
                H[k] = 0
            for i in range(nd):
                fid = f0_id[i]
                if fid >= 0:
                    for k in range(nk):
                        H[k] += cb[fid, k] * pbar[i, k]
                    for k in range(nk):
                        alpha[i, k] = abs(cb[fid, k])
                    if local:
                        for k in range(nk):
                            ahi[i, k] = cb[fid, k]
                        for k in range(nk):
                            alo[i, k] = cb[fid, k]
                else:
                    for k in range(nk):
                        alpha[i, k] = 0
                    if local:
                        for k in range(nk):
                            ahi[i, k] = 0
                        for k in range(nk):
                            alo[i, k] = 0
            _inputs(gu_id, u_par, sgn[0], pbar, half, cb, H, sw, sr, ulo, uhi,
                    alpha, ahi, alo, local, nk)
            _inputs(gd_id, d_par, sgn[1], pbar, half, cb, H, sw, sr, ulo, uhi,
                    alpha, ahi, alo, local, nk)
            for i in range(nd):
                if local:
                    for k in range(nk):
                        alpha[i, k] = max(abs(ahi[i, k]), abs(alo[i, k]))
                for k in range(nk):
                    H[k] += alpha[i, k] * half[i, k]
            vb = vbase[base:base + nk]
            vi = vin[base:base + nk]
            o = out[base:base + nk]
            if clamp == 0:
                for k in range(nk):
                    o[k] = a_base * vb[k] + b_new * (vi[k] + dt * H[k])
            else:
                for k in range(nk):
                    val = min(a_base * vb[k] + b_new * (vi[k] + dt * H[k]), cb[l_id, k])
                    o[k] = max(val, cb[g_id, k]) if clamp == 2 else val


@nb.njit(parallel=True, **_JIT)
def derivatives(vin, pm, pp, shape, pstr, g, inv_h, scheme, K, axis, rows_per, n_segments,
                nchunks):
    """One-sided derivatives along ``axis`` into unpadded C-order arrays (generic path)."""
    nd = shape.shape[0]
    n_last = shape[nd - 1]
    pitch = n_last + 2 * g
    L = (rows_per - 1) * pitch + n_last
    per = (n_segments + nchunks - 1) // nchunks
    for ch in nb.prange(nchunks):
        bm = np.empty(L, vin.dtype)
        bp = np.empty(L, vin.dtype)
        idx = np.zeros(max(nd - 1, 1), np.int64)
        for q in range(ch * per, min(n_segments, ch * per + per)):
            base, rows, nk = _segment_start(q, shape, pstr, g, rows_per, idx)
            row_derivatives(vin, base, pstr[axis], nk, inv_h[axis], scheme, K, bm, bp)
            first = 0
            for d in range(nd - 1):
                first = first * shape[d] + idx[d]
            for jj in range(rows):
                o = (first + jj) * n_last
                for k in range(n_last):
                    pm[o + k] = bm[jj * pitch + k]
                    pp[o + k] = bp[jj * pitch + k]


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
