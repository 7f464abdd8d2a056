"""The generic stage: any system's own batched Hamiltonian, numpy or torch, over the whole grid.

A system without a compiled form (not control-affine, or declared
``array_module = "torch"``, or any system under ``SolverSettings(kernel="generic")``)
is solved with the same global Lax-Friedrichs scheme as the fused kernel, in three
passes per Runge-Kutta stage:

1. per axis, one numba pass writes the central costate ``(p- + p+) / 2`` into a
   preallocated buffer and adds ``alpha_i (p+ - p-) / 2`` into the dissipation sum (the
   costate-independent ``alpha_i`` are evaluated once per solve, a scalar where constant);
2. the system's ``hamiltonian(x, p, xp)`` once over the whole grid; for a torch system
   on tensors that share memory with the numpy buffers (``torch.from_numpy``, made once);
3. one numba pass ``a V_base + b (V + dt (H + diss))`` with the clamp, into the padded output.

So the only whole-grid temporaries are those of the system's own formula. The numbers
equal the fused kernel's to round-off (the same stencils, the same ``alpha``).
"""

from __future__ import annotations

import contextlib
import time

import numba as nb
import numpy as np

from reachbench.core.cfl import max_cfl_rate
from reachbench.core.errors import UsageError
from reachbench.core.systems import ControlAffineSystem

from .kernels import _JIT, _segment_start, row_derivatives

ARRAY_MODULES = ("any", "numpy", "torch")

#: The pieces of a generic stage that :attr:`GenericStage.profile` times.
PIECES = ("derivatives+dissipation", "hamiltonian", "update+clamp")


def array_module(system) -> str:
    """The system's declared array module (``AbstractSystem.array_module``)."""
    name = getattr(system, "array_module", "any")
    if name not in ARRAY_MODULES:
        raise UsageError(f"system {system.name!r}: array_module {name!r} is not valid; "
                         f"choose from: {', '.join(ARRAY_MODULES)}")
    return name


def uses_generic(system, settings) -> bool:
    """Whether ``solve`` takes the generic path for ``system`` under ``settings``."""
    return (settings.kernel == "generic" or not isinstance(system, ControlAffineSystem)
            or array_module(system) == "torch")


class Bridge:
    """Calls a system's methods in its array module on numpy data; results come back as numpy."""

    def __init__(self, system):
        self.torch = None
        if array_module(system) == "torch":
            import torch  # lazily: only a torch system's solve imports it

            self.torch = torch
        self.xp = self.torch or np

    def wrap(self, a: np.ndarray):
        """``a`` in the system's array module; a torch tensor shares ``a``'s memory."""
        return a if self.torch is None else self.torch.from_numpy(a)

    def call(self, method, *args):
        if self.torch is None:
            return method(*args, np)
        with self.torch.no_grad():
            return method(*args, self.torch)

    def numpy(self, r, dtype) -> np.ndarray:
        if self.torch is not None and isinstance(r, self.torch.Tensor):
            r = r.detach().numpy()
        return np.asarray(r, dtype=dtype)


def components64(grid, bridge: Bridge) -> tuple:
    """The sparse grid components in float64, writable (``from_numpy`` refuses read-only)."""
    return tuple(bridge.wrap(np.array(c, np.float64)) for c in grid.components(sparse=True))


def boundary(system, grid, problem: str):
    """``(target, obstacle or None)`` on the grid in float64, through the system's module."""
    bridge = Bridge(system)
    x = components64(grid, bridge)

    def full(method):
        return np.broadcast_to(bridge.numpy(bridge.call(method, x), np.float64), grid.shape)

    return full(system.target), (full(system.obstacle) if problem == "brat" else None)


def cfl_rate(system, grid) -> float:
    """``max_x sum_i alpha_i / dx_i`` (:func:`reachbench.core.cfl.max_cfl_rate`) in the system's module."""
    if array_module(system) != "torch":
        return max_cfl_rate(system, grid)
    bridge = Bridge(system)
    alphas = bridge.call(system.dissipation_bounds, components64(grid, bridge))
    rate = sum(bridge.numpy(a, np.float64) / h for a, h in zip(alphas, grid.spacings))
    return float(np.max(np.broadcast_to(rate, grid.shape)))


@contextlib.contextmanager
def torch_threads(system, settings, generic: bool):
    """torch's intra-op threads set from ``settings.threads`` for a torch solve, then restored."""
    if not generic or settings.threads is None or array_module(system) != "torch":
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(settings.threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _compact(alpha, shape, dtype) -> np.ndarray:
    """A bound as a length-1 array where constant, else flat over the grid (both ``dtype``)."""
    a = np.asarray(alpha, dtype=np.float64)
    if a.size == 1 or np.all(a == a.flat[0]):
        return np.full(1, a.flat[0], dtype)
    return np.ascontiguousarray(np.broadcast_to(a, shape), dtype).reshape(-1)


class GenericStage:
    """One TVD-RK stage through the system's own batched Hamiltonian (see the module docstring).

    ``profile``: set it to a dict to accumulate seconds per piece (:data:`PIECES`).
    """

    def __init__(self, marcher, target, obstacle):
        if marcher.settings.dissipation == "local":
            raise UsageError("dissipation 'local' needs a control-affine system; use 'global'")
        self.m, grid, dtype = marcher, marcher.grid, marcher.dtype
        self.bridge = bridge = Bridge(marcher.system)
        x64 = components64(grid, bridge)
        alphas = bridge.call(marcher.system.dissipation_bounds, x64)
        self.alphas = [_compact(bridge.numpy(a, np.float64), grid.shape, dtype) for a in alphas]
        # the Hamiltonian works in the solver's precision, like the fused kernel
        self.x = tuple(bridge.wrap(np.array(bridge.numpy(c, np.float64), dtype)) for c in x64)
        self.p = np.empty((grid.ndim, grid.size), dtype)
        self.p_in = tuple(bridge.wrap(self.p[d].reshape(grid.shape)) for d in range(grid.ndim))
        self.acc = np.empty(grid.size, dtype)
        self.target = np.ascontiguousarray(target, dtype).reshape(-1)
        self.obstacle = self.target if obstacle is None else np.ascontiguousarray(obstacle, dtype).reshape(-1)
        self.half_scale = (0.5 * marcher.deriv_scale).astype(dtype)  # also halves p- + p+
        self.profile: dict | None = None

    def hamiltonian(self) -> np.ndarray:
        """The system's ``H(x, p)`` at the buffered costates, flat, contiguous, in the dtype."""
        m = self.m
        h = self.bridge.numpy(self.bridge.call(m.system.hamiltonian, self.x, self.p_in), m.dtype)
        if h.shape != m.grid.shape:
            h = np.broadcast_to(h, m.grid.shape)
        return np.ascontiguousarray(h).reshape(-1)

    def __call__(self, vin, vbase, out, a, b, dt, clamp) -> None:
        m, f = self.m, self.m.dtype.type
        clock = self.profile is not None and time.perf_counter()
        flat = vin.reshape(-1)
        for d in range(m.grid.ndim):
            lf_axis(flat, self.p[d], self.acc, self.alphas[d], m.shape, m.pstr, m.g, self.half_scale,
                    m.inv_eps, m.scheme, m.K, d, m.rows_per, m.n_segments, m.nchunks, d == 0)
        clock = self._tick(PIECES[0], clock)
        ham = self.hamiltonian()
        clock = self._tick(PIECES[1], clock)
        lf_update(out.reshape(-1), flat, vbase.reshape(-1), ham, self.acc, f(a), f(b), f(dt),
                  self.target, self.obstacle, clamp, m.shape, m.pstr, m.g, m.rows_per,
                  m.n_segments, m.nchunks)
        self._tick(PIECES[2], clock)

    def _tick(self, piece: str, clock):
        if self.profile is None:
            return clock
        now = time.perf_counter()
        self.profile[piece] = self.profile.get(piece, 0.0) + now - clock
        return now


@nb.njit(parallel=True, **_JIT)
def lf_axis(vin, p, acc, alpha, shape, pstr, g, f, ie, scheme, K, axis, rows_per, n_segments,
            nchunks, first):
    """Central costate ``p = (p- + p+) / 2`` along ``axis`` and ``acc (+)= alpha (p+ - p-) / 2``.

    ``f`` holds half the derivative scale, so the pair sum and difference come out halved;
    ``alpha`` has length 1 (a constant bound) or one entry per node; ``first`` starts the sum.
    """
    nd = shape.shape[0]
    n_last = shape[nd - 1]
    pitch = n_last + 2 * g
    L = (rows_per - 1) * pitch + n_last
    per = (n_segments + nchunks - 1) // nchunks
    scalar = alpha.shape[0] == 1
    a0 = alpha[0]
    for ch in nb.prange(nchunks):
        bm = np.empty(L, vin.dtype)
        bp = np.empty(L, vin.dtype)
        idx = np.zeros(max(nd - 1, 1), np.int64)
        for q in range(ch * per, min(n_segments, ch * per + per)):
            base, rows, nk = _segment_start(q, shape, pstr, g, rows_per, idx)
            row_derivatives(vin, base, pstr[axis], nk, f[axis], ie[axis], scheme, K, bm, bp)
            row0 = 0
            for d in range(nd - 1):
                row0 = row0 * shape[d] + idx[d]
            for jj in range(rows):
                o = (row0 + jj) * n_last
                lm = bm[jj * pitch:jj * pitch + n_last]
                rp = bp[jj * pitch:jj * pitch + n_last]
                pr = p[o:o + n_last]
                ac = acc[o:o + n_last]
                # four plain loops, each vectorisable (no per-node branch)
                if scalar and first:
                    for k in range(n_last):
                        pr[k] = lm[k] + rp[k]
                        ac[k] = (rp[k] - lm[k]) * a0
                elif scalar:
                    for k in range(n_last):
                        pr[k] = lm[k] + rp[k]
                        ac[k] += (rp[k] - lm[k]) * a0
                else:
                    al = alpha[o:o + n_last]
                    if first:
                        for k in range(n_last):
                            pr[k] = lm[k] + rp[k]
                            ac[k] = (rp[k] - lm[k]) * al[k]
                    else:
                        for k in range(n_last):
                            pr[k] = lm[k] + rp[k]
                            ac[k] += (rp[k] - lm[k]) * al[k]


@nb.njit(parallel=True, **_JIT)
def lf_update(out, vin, vbase, ham, acc, a, b, dt, target, obstacle, clamp, shape, pstr, g,
              rows_per, n_segments, nchunks):
    """``out = a vbase + b (vin + dt (ham + acc))`` on the padded interior, then the clamp."""
    nd = shape.shape[0]
    n_last = shape[nd - 1]
    pitch = n_last + 2 * g
    per = (n_segments + nchunks - 1) // nchunks
    for ch in nb.prange(nchunks):
        idx = np.zeros(max(nd - 1, 1), np.int64)
        for q in range(ch * per, min(n_segments, ch * per + per)):
            base, rows, nk = _segment_start(q, shape, pstr, g, rows_per, idx)
            row0 = 0
            for d in range(nd - 1):
                row0 = row0 * shape[d] + idx[d]
            for jj in range(rows):
                c = base + jj * pitch
                o = (row0 + jj) * n_last
                ov, vi, vb = out[c:c + n_last], vin[c:c + n_last], vbase[c:c + n_last]
                h, ac = ham[o:o + n_last], acc[o:o + n_last]
                lt, gt = target[o:o + n_last], obstacle[o:o + n_last]
                for k in range(n_last):
                    val = a * vb[k] + b * (vi[k] + dt * (h[k] + ac[k]))
                    if clamp >= 1:
                        val = min(val, lt[k])
                    if clamp == 2:
                        val = max(val, gt[k])
                    ov[k] = val
