"""The generic stage: any system's own batched Hamiltonian, numpy or torch, on the grid.

A system without a compiled form (not control-affine, or declared
``array_module = "torch"``, or any system under ``SolverSettings(kernel="generic")``)
is solved with the same global Lax-Friedrichs scheme as the fused kernel, in three
passes per Runge-Kutta stage:

1. one numba pass over all axes writes the central costates ``(p- + p+) / 2`` into
   preallocated buffers and sums the dissipation ``sum_i alpha_i (p+ - p-) / 2`` (the
   costate-independent ``alpha_i`` are evaluated once per solve, a scalar where constant);
2. the system's batched ``hamiltonian(x, p, xp)`` on blocks of the grid (views, no
   copies; for a torch system tensors that share the numpy buffers' memory,
   ``torch.from_numpy``, made once per solve);
3. one numba pass ``a V_base + b (V + dt (H + diss))`` with the clamp, into the padded output.

The numbers equal the fused kernel's to round-off (the same stencils, the same ``alpha``:
``ControlAffineSystem.dissipation_bounds`` is the kernel's formula).
"""

from __future__ import annotations

import contextlib
import time
from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np

from reachbench.core.cfl import max_cfl_rate
from reachbench.core.errors import UsageError
from reachbench.core.systems import ControlAffineSystem
from .kernels import _JIT, _first_row, _segment_start, row_derivatives

ARRAY_MODULES = ("any", "numpy", "torch")

#: The pieces of a generic stage that :attr:`GenericStage.profile` times.
PIECES = ("derivatives+dissipation", "hamiltonian", "update+clamp")

#: Nodes per Hamiltonian call: the formula's temporaries (a few per call) stay in L2.
BLOCK_NODES = 65536


def array_module(system) -> str:
    """The system's declared array module (``AbstractSystem.array_module``)."""
    name = getattr(system, "array_module", "any")
    if name not in ARRAY_MODULES:
        raise UsageError(f"system {system.name!r}: array_module {name!r} is not valid; "
                         f"choose from: {', '.join(ARRAY_MODULES)}")
    return name


def uses_generic(system, settings) -> bool:
    """Whether ``solve`` takes the generic path for ``system`` under ``settings``."""
    # the compiled kernel plays box inputs only: a ball set takes this path too
    return (settings.kernel == "generic" or not isinstance(system, ControlAffineSystem)
            or not system.has_box_inputs or array_module(system) == "torch")


class Bridge:
    """Calls a system's methods in its array module on numpy data; results come back as numpy."""

    def __init__(self, system):
        self.torch = None
        if array_module(system) == "torch":
            import torch  # lazily: only a torch system's solve imports it
            self.torch = torch

    def wrap(self, a: np.ndarray):
        """``a`` in the system's array module; a torch tensor shares ``a``'s memory."""
        return a if self.torch is None else self.torch.from_numpy(a)

    def call(self, method, *args):
        if self.torch is None:
            return method(*args, np)
        with self.torch.no_grad():
            return method(*args, self.torch)

    def numpy(self, r, dtype) -> np.ndarray:  # a CPU tensor's .numpy() shares its memory
        return np.asarray(r.numpy() if self.torch is not None and isinstance(r, self.torch.Tensor) else r,
                          dtype=dtype)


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


class _NumpyBounds:
    """A torch system as :mod:`reachbench.core.cfl` sees it: its bounds on numpy components."""

    def __init__(self, system):
        self.system, self.bridge = system, Bridge(system)

    def dissipation_bounds(self, x, xp):
        x = tuple(self.bridge.wrap(np.array(c, np.float64)) for c in x)
        alphas = self.bridge.call(self.system.dissipation_bounds, x)
        return tuple(self.bridge.numpy(a, np.float64) for a in alphas)


def numpy_bounds(system):
    """``system``, or for a torch system a stand-in whose ``dissipation_bounds`` take numpy."""
    return _NumpyBounds(system) if array_module(system) == "torch" else system


def cfl_rate(system, grid) -> float:
    """:func:`reachbench.core.cfl.max_cfl_rate` for any system, torch ones included."""
    return max_cfl_rate(numpy_bounds(system), grid)


@contextlib.contextmanager
def torch_threads(system, generic: bool):
    """A torch solve: torch's own (intra-op) threads at 1, restored afterwards.

    The solver's threads evaluate the blocks instead (torch releases the GIL in its ops):
    one join per stage rather than an OpenMP barrier per tensor op, which on a loaded
    machine cost 10x (reports/BENCHMARKS.md).
    """
    if not generic or array_module(system) != "torch":
        yield
        return
    import torch  # only a torch system's solve imports it
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _pack(alphas, shape, dtype):
    """Bounds as (rows, constants, row index per axis): a constant is a scalar, not an array."""
    rows, const, index = [], np.zeros(len(alphas), dtype), np.full(len(alphas), -1, np.int64)
    for d, alpha in enumerate(alphas):
        a = np.asarray(alpha, dtype=np.float64)
        if a.size == 1 or np.all(a == a.flat[0]):
            const[d] = a.flat[0]
        else:
            index[d] = len(rows)
            rows.append(np.broadcast_to(a, shape).reshape(-1))
    packed = np.array(rows, dtype) if rows else np.zeros((1, 1), dtype)
    return packed, const, index


class GenericStage:
    """One TVD-RK stage through the system's own batched Hamiltonian (see the module docstring).

    The Hamiltonian runs on blocks of about :data:`BLOCK_NODES` nodes (leading-axis slabs),
    whose temporaries stay in cache: half numpy's whole-grid time, a fraction of torch's
    (reports/BENCHMARKS.md); the solver's threads share the blocks (ufuncs and torch ops
    release the GIL). ``profile``: a dict to accumulate seconds per piece (:data:`PIECES`).
    """

    def __init__(self, marcher, target, obstacle):
        if marcher.settings.dissipation == "local":
            raise UsageError("dissipation 'local' needs a control-affine system with box inputs "
                             "(the compiled kernel); use 'global'")
        self.m, grid, dtype = marcher, marcher.grid, marcher.dtype
        self.bridge = bridge = Bridge(marcher.system)
        alphas = numpy_bounds(marcher.system).dissipation_bounds(grid.components(sparse=True), np)
        self.alphas = _pack(alphas, grid.shape, dtype)
        # the Hamiltonian works in the solver's precision, like the fused kernel
        x = [np.array(c, dtype) for c in grid.components(sparse=True)]
        self.p = np.empty((grid.ndim, grid.size), dtype)
        self.acc = np.empty(grid.size, dtype)
        self.ham = np.empty(grid.shape, dtype)
        p = [self.p[d].reshape(grid.shape) for d in range(grid.ndim)]
        step = max(1, BLOCK_NODES * grid.shape[0] // grid.size)
        self.blocks = []
        for cut in (slice(lo, lo + step) for lo in range(0, grid.shape[0], step)):
            # views, no copies: of the (sparse) components only the first varies along axis 0
            self.blocks.append((cut, tuple(bridge.wrap(c) for c in [x[0][cut], *x[1:]]),
                                tuple(bridge.wrap(c[cut]) for c in p)))
        threads = nb.get_num_threads()
        self.pool = (ThreadPoolExecutor(threads, thread_name_prefix="gridsolver-hamiltonian")
                     if threads > 1 and len(self.blocks) > 1 else None)
        self.target = np.ascontiguousarray(target, dtype).reshape(-1)
        self.obstacle = self.target if obstacle is None else np.ascontiguousarray(obstacle, dtype).reshape(-1)
        self.half_scale = (0.5 * marcher.deriv_scale).astype(dtype)  # also halves p- + p+
        self.profile: dict | None = None

    def close(self) -> None:
        if self.pool is not None:
            self.pool, pool = None, self.pool
            pool.shutdown()

    def _block(self, block) -> None:
        cut, x, p = block
        self.ham[cut] = self.bridge.numpy(self.bridge.call(self.m.system.hamiltonian, x, p), self.m.dtype)

    def hamiltonian(self) -> np.ndarray:
        """The system's ``H(x, p)`` at the buffered costates, flat, in the dtype."""
        # list() re-raises a block's exception
        list(map(self._block, self.blocks) if self.pool is None else self.pool.map(self._block, self.blocks))
        return self.ham.reshape(-1)

    def __call__(self, vin, vbase, out, a, b, dt, clamp) -> None:
        m, f = self.m, self.m.dtype.type
        clock = self.profile is not None and time.perf_counter()
        flat = vin.reshape(-1)
        lf_costates(flat, self.p, self.acc, *self.alphas, m.shape, m.pstr, m.g, self.half_scale,
                    m.inv_eps, m.scheme, m.K, m.rows_per, m.n_segments, m.nchunks)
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
def lf_costates(vin, p, acc, alpha_rows, alpha_const, alpha_row, shape, pstr, g, f, ie, scheme, K,
                rows_per, n_segments, nchunks):
    """Central costates ``p[d] = (p- + p+) / 2`` and ``acc = sum_d alpha_d (p+ - p-) / 2``.

    All axes in one sweep, segment by segment, so the segment's ``acc`` stays in cache
    across the axes. ``f`` holds half the derivative scale (the pair sum and difference
    come out halved). Axis ``d``'s bound is the row ``alpha_row[d]`` of ``alpha_rows``
    (one entry per node), or the constant ``alpha_const[d]`` where ``alpha_row[d] < 0``.
    """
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
            row0 = _first_row(shape, idx)
            for axis in range(nd):
                row_derivatives(vin, base, pstr[axis], nk, f[axis], ie[axis], scheme, K, bm, bp)
                a0 = alpha_const[axis]
                r = alpha_row[axis]
                for jj in range(rows):
                    o = (row0 + jj) * n_last
                    lm = bm[jj * pitch:jj * pitch + n_last]
                    rp = bp[jj * pitch:jj * pitch + n_last]
                    pr = p[axis, o:o + n_last]
                    ac = acc[o:o + n_last]
                    # plain loops without a per-node branch, so that each vectorises
                    if r < 0 and axis == 0:
                        for k in range(n_last):
                            pr[k] = lm[k] + rp[k]
                            ac[k] = (rp[k] - lm[k]) * a0
                    elif r < 0:
                        for k in range(n_last):
                            pr[k] = lm[k] + rp[k]
                            ac[k] += (rp[k] - lm[k]) * a0
                    else:
                        al = alpha_rows[r, o:o + n_last]
                        if axis == 0:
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
    n_last = shape[-1]
    per = (n_segments + nchunks - 1) // nchunks
    for ch in nb.prange(nchunks):
        idx = np.zeros(max(shape.shape[0] - 1, 1), np.int64)
        for q in range(ch * per, min(n_segments, ch * per + per)):
            base, rows, nk = _segment_start(q, shape, pstr, g, rows_per, idx)
            row0 = _first_row(shape, idx)
            for jj in range(rows):
                c = base + jj * (n_last + 2 * g)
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
