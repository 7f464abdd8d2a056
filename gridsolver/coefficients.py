"""Evaluate a control-affine system's coefficients once, compactly, for the kernels.

numba cannot call the system's Python methods, so the drift and input matrices are
evaluated with numpy on the *sparse* grid (one broadcastable coordinate vector per
axis). A coefficient that depends on few axes stays small: Air3D's ``cos(x3)`` is a
101-vector, not a 101^3 array, so the fused kernel reads it from cache instead of
memory. Plain ``0.0`` entries and all-zero arrays are structural zeros and skipped.
Input bounds that depend on the state (a speed limit masking the acceleration) are
coefficients like any other: the kernels then read each input's centre, radius and
magnitude per node instead of as runtime scalars.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reachbench.core.systems.base import Box
from reachbench.core.systems.input_bounds import centre_radius, magnitude


@dataclass(frozen=True)
class CompactStore:
    """Coefficients packed for the kernels: data, offsets and per-axis strides."""

    data: np.ndarray  # all coefficients, concatenated
    offsets: np.ndarray  # (n_coef,) start of each in ``data``
    strides: np.ndarray  # (n_coef, ndim) element strides; 0 along broadcast axes


class _StoreBuilder:
    def __init__(self, shape: tuple[int, ...], dtype: np.dtype) -> None:
        self.shape = shape
        self.dtype = dtype
        self.chunks: list[np.ndarray] = []
        self.strides: list[list[int]] = []
        self.constants: dict[float, int] = {}
        self.size = 0

    def add(self, value, *, keep_zero: bool = False) -> int:
        """Register a coefficient; return its id, or -1 for a structural zero."""
        nd = len(self.shape)
        if isinstance(value, (int, float)) or np.ndim(value) == 0:
            v = float(value)
            if v == 0.0 and not keep_zero:
                return -1
            if v in self.constants:
                return self.constants[v]
            arr = np.full((1,) * nd, v)
        else:
            arr = np.asarray(value, dtype=np.float64)
            if arr.ndim > nd:
                raise ValueError(f"coefficient of shape {arr.shape} has more axes than the grid")
            arr = arr.reshape((1,) * (nd - arr.ndim) + arr.shape)
            if np.broadcast_shapes(arr.shape, self.shape) != self.shape:
                raise ValueError(f"coefficient of shape {arr.shape} does not fit grid {self.shape}")
            if not keep_zero and not np.any(arr):
                return -1
        compact = np.ascontiguousarray(arr, dtype=self.dtype)
        strides, step = [0] * nd, 1
        for d in range(nd - 1, -1, -1):
            if compact.shape[d] > 1:
                strides[d] = step
                step *= compact.shape[d]
        cid = len(self.chunks)
        self.chunks.append(compact.ravel())
        self.strides.append(strides)
        if arr.size == 1:
            self.constants[float(arr.ravel()[0])] = cid
        return cid

    def build(self) -> CompactStore:
        sizes = [c.size for c in self.chunks]
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if sizes else np.zeros(0, np.int64)
        data = np.concatenate(self.chunks) if self.chunks else np.zeros(1, self.dtype)
        strides = np.asarray(self.strides, np.int64).reshape(len(self.chunks), len(self.shape))
        return CompactStore(data.astype(self.dtype), offsets, strides)


@dataclass(frozen=True)
class AffineTables:
    """Everything the fused affine kernel needs about the system on this grid."""

    store: CompactStore
    f0_id: np.ndarray  # (ndim,)
    gu_id: np.ndarray  # (ndim, n_controls)
    gd_id: np.ndarray  # (ndim, n_disturbances)
    u_par: np.ndarray  # (3, n_controls): centre, radius, magnitude
    d_par: np.ndarray  # (3, n_disturbances)
    signs: np.ndarray  # (control sign, disturbance sign): +1 maximise, -1 minimise
    l_id: int
    g_id: int  # -1 without obstacle
    #: Per input (centre, radius, magnitude) coefficient ids (-1: zero) where the
    #: player's bounds depend on the state; empty: the runtime scalars of u_par/d_par.
    u_nodal: tuple[tuple[int, int, int], ...] = ()
    d_nodal: tuple[tuple[int, int, int], ...] = ()


def _box_params(box, dtype) -> np.ndarray:
    return np.array([box.center, box.radius, box.magnitude], dtype=dtype).reshape(3, box.dim)


def _player_bounds(builder: _StoreBuilder, bounds, box, dtype):
    """``(params, nodal ids)`` of one player's input bounds on the sparse grid.

    Bounds that come back as plain numbers are the constant box: runtime scalars, as
    before, so constant boxes compile to the same kernel. Otherwise each input's
    centre, radius and magnitude become coefficients read per node.
    """
    lo, hi = bounds
    if all(isinstance(v, (int, float)) for v in (*lo, *hi)):
        return _box_params(Box(lo, hi), dtype), ()
    nodal = []
    for a, b in zip(lo, hi):
        c, r = centre_radius(a, b)
        nodal.append(tuple(builder.add(v) for v in (c, r, magnitude(a, b, np))))
    return _box_params(box, dtype), tuple(nodal)


def affine_tables(system, grid, dtype, with_obstacle: bool) -> AffineTables:
    """Evaluate drift, input matrices, target (and obstacle) compactly on ``grid``."""
    x = grid.components(sparse=True)
    builder = _StoreBuilder(grid.shape, np.dtype(dtype))
    nd = grid.ndim
    f0 = system.drift(x, np)
    gu = system.control_matrix(x, np)
    gd = system.disturbance_matrix(x, np)
    m, q = system.control_box.dim, system.disturbance_box.dim
    f0_id = np.array([builder.add(f0[i]) for i in range(nd)], np.int64)
    gu_id = np.array([[builder.add(gu[i][j]) for j in range(m)] for i in range(nd)], np.int64)
    gd_id = np.array([[builder.add(gd[i][j]) for j in range(q)] for i in range(nd)], np.int64)
    l_id = builder.add(system.target(x, np), keep_zero=True)
    g_id = builder.add(system.obstacle(x, np), keep_zero=True) if with_obstacle else -1
    sign_u = system.control_sign
    u_par, u_nodal = _player_bounds(builder, system.control_bounds(x, np), system.control_box, dtype)
    d_par, d_nodal = _player_bounds(builder, system.disturbance_bounds(x, np),
                                    system.disturbance_box, dtype)
    return AffineTables(
        store=builder.build(),
        f0_id=f0_id,
        gu_id=gu_id.reshape(nd, m),
        gd_id=gd_id.reshape(nd, q),
        u_par=u_par,
        d_par=d_par,
        signs=np.array([sign_u, -sign_u], dtype=dtype),
        l_id=int(l_id),
        g_id=int(g_id),
        u_nodal=u_nodal,
        d_nodal=d_nodal,
    )

