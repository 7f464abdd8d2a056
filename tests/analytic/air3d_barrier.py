"""The analytic Air3D barrier at time-to-go T, by characteristics (a test reference).

Air3D (``reachbench.core.systems.air3d``) in time-to-go ``s``: ``V_s = min(0, H)``,
``H(x, p) = p1 (-v_e + v_p cos x3) + p2 v_p sin x3 + w |sigma| - w |p3|`` with the
evader's switching function ``sigma = p1 x2 - p2 x1 - p3`` (``a = w sgn sigma``
maximises) and the pursuer's ``p3`` (``b = -w sgn p3`` minimises). Along a
characteristic ``dx/ds = -f(x, a, b)``, ``dp/ds = H_x = (-a p2, a p1,
v_p (-p1 sin x3 + p2 cos x3))``, ``V`` and ``H`` are constant, and in closed form
``d sigma/ds = -v_e p2`` and ``d p3/ds = v_p (-p1 sin x3 + p2 cos x3)``: the inputs
switch where these cross zero (the integrator lands on each switch).

The target boundary is the cylinder ``x = (beta cos th, beta sin th, psi)`` with
outward normal ``p = (cos th, sin th, 0)``, where ``H = v_p cos(th - psi) - v_e cos
th`` (Merz's game of two identical cars: ``v_e = v_p``). The zero level of ``V(., T)``
is made of three sheets:

* ``front``: characteristics from the usable part (``H < 0``), at ``s = T``;
* ``barrier``: characteristics from the boundary of the usable part (``H = 0``:
  ``psi = 0`` and ``psi = 2 th`` when ``v_e = v_p``), at every ``s`` in ``(0, T]``:
  the semipermeable surface (Isaacs) that bounds the tube at the sides;
* ``target``: the non-usable part (``H >= 0``), where the tube does not grow.

Where sheets cross (the kinks of the zero level) the part beyond the crossing is
inside the tube: :func:`envelope` drops each point that lies on the inner side of
another sheet's tangent plane nearby (an exact test up to a curvature allowance),
and points deep inside a coarse grid solution's BRT.

Validated against the grid solution's convergence (``test_zero_level_air3d.py``,
``benchmarks/bench_zero_level.py``): on the ``barrier`` and ``target`` sheets
``|V_h|`` at the points falls as the grid refines (barrier sheet, one point per
0.02-cube, 151^3 witness: RMS 2.65e-3 / 1.91e-3 / 1.51e-3 / 1.34e-3 on 45 / 68 / 101
/ 151 nodes per axis away from the target and the line ``psi = 0``; 1.1e-2 to 5.6e-3
at order 0.5 on that line, where the barrier meets the target). The points kept of
the ``front`` sheet and of the singular families do not converge (their ``|V_h|``
stays at 6e-3 and 1.4e-2): not all of them lie on the zero level, so they serve
:func:`envelope` only and are no test reference. Near the target (``r < 0.27``) the
barrier sheet's ``|V_h|`` stops falling at 1.9e-4, about the construction's own
accuracy there (``H`` is kept to 1e-4: a switch inside a step is found by a linear
guess).

Singular arcs (``sigma = 0`` or ``p3 = 0`` on an interval, a player going straight)
start only from measure-zero initial conditions (``th`` in ``{0, pi}``, ``psi = th
+ pi``), which the regular sampling avoids; the characteristics leaving them at
every time (``_singular``, kind ``SINGULAR``) are the unvalidated part above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Sheets (``BarrierSample.kind``); only BARRIER and TARGET pass the convergence test.
FRONT, BARRIER, TARGET, SINGULAR = 0, 1, 2, 3
#: Tie-break of a switching function this close to zero: its derivative decides.
_TIE = 1e-12
#: Duration of the forced turn that leaves a singular arc.
_KICK = 1e-4


@dataclass(frozen=True)
class BarrierSample:
    """Points on (or, before :func:`envelope`, beside) the zero level of ``V(., T)``.

    Attributes
    ----------
    points, normals : numpy.ndarray
        ``(N, 3)`` states (``x3`` in ``[-pi, pi)``) and unit outward normals (``grad V``).
    kind : numpy.ndarray
        ``(N,)`` sheet: 0 front, 1 barrier, 2 target.
    """

    points: np.ndarray
    normals: np.ndarray
    kind: np.ndarray

    def subset(self, keep: np.ndarray) -> "BarrierSample":
        """The points where ``keep`` holds."""
        return BarrierSample(self.points[keep], self.normals[keep], self.kind[keep])


def _inputs(x, p, w, v_e, v_p):
    """Optimal bang-bang inputs; at a switching function's zero its derivative decides,
    and on a singular arc (both zero) the player goes straight."""
    sigma = p[:, 0] * x[:, 1] - p[:, 1] * x[:, 0] - p[:, 2]
    dsigma = -v_e * p[:, 1]
    dp3 = v_p * (-p[:, 0] * np.sin(x[:, 2]) + p[:, 1] * np.cos(x[:, 2]))
    a = w * np.where(np.abs(sigma) > _TIE, np.sign(sigma), np.sign(dsigma))
    b = -w * np.where(np.abs(p[:, 2]) > _TIE, np.sign(p[:, 2]), np.sign(dp3))
    return a, b, sigma, dsigma, dp3


def hamiltonian(system, x, p):
    """``H(x, p)`` of the game at ``(N, 3)`` states and costates (constant along a
    characteristic)."""
    v_e, v_p, w = float(system.v_e), float(system.v_p), float(system.omega_max)
    sigma = p[:, 0] * x[:, 1] - p[:, 1] * x[:, 0] - p[:, 2]
    return (p[:, 0] * (-v_e + v_p * np.cos(x[:, 2])) + p[:, 1] * v_p * np.sin(x[:, 2])
            + w * np.abs(sigma) - w * np.abs(p[:, 2]))


def _rhs(x, p, a, b, v_e, v_p):
    dx = np.stack([v_e - v_p * np.cos(x[:, 2]) - a * x[:, 1],
                   -v_p * np.sin(x[:, 2]) + a * x[:, 0], a - b], axis=1)
    dp = np.stack([-a * p[:, 1], a * p[:, 0],
                   v_p * (-p[:, 0] * np.sin(x[:, 2]) + p[:, 1] * np.cos(x[:, 2]))], axis=1)
    return dx, dp


def _crossing(f, df, h):
    """Time to the zero of ``f`` ahead (linear estimate), else ``h``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -f / df
    return np.where((f * df < 0) & (np.abs(f) > _TIE) & (t < h), t, h)


def characteristics(x0, p0, system, outputs, dt: float = 2e-3, hold=None):
    """Integrate characteristics backward in time from ``(x0, p0)``, RK4 per input arc.

    Parameters
    ----------
    x0, p0 : numpy.ndarray
        ``(N, 3)`` initial states and costates.
    system : Air3D
        Its ``v_e``, ``v_p``, ``omega_max``.
    outputs : sequence of float
        Increasing times-to-go ``> 0`` at which states are recorded.
    dt : float
        Largest step; steps also end at every switch and output time.
    hold : tuple of numpy.ndarray, optional
        ``(until_e, leave_e, until_p, leave_p)``: the evader (pursuer) of each
        characteristic goes straight (the singular input 0) up to ``until_e``
        (``until_p``), then turns with ``leave * omega`` for ``_KICK`` before its
        switching function takes over (a departure from a singular arc); a negative
        ``until`` holds nothing.

    Returns
    -------
    xs, ps : numpy.ndarray
        ``(len(outputs), N, 3)`` states and costates.
    """
    v_e, v_p, w = float(system.v_e), float(system.v_p), float(system.omega_max)
    x, p = np.array(x0, dtype=float), np.array(p0, dtype=float)
    s = np.zeros(len(x))
    xs, ps = [], []
    for target in outputs:
        while True:
            left = target - s
            active = left > 1e-13
            if not active.any():
                break
            xa, pa = x[active], p[active]
            a, b, sigma, dsigma, dp3 = _inputs(xa, pa, w, v_e, v_p)
            h = np.minimum(dt, left[active])
            h = _crossing(sigma, dsigma, h)
            h = np.maximum(_crossing(pa[:, 2], dp3, h), 1e-12)
            if hold is not None:
                sa, free = s[active], np.minimum(dt, left[active])
                for k, u in ((0, a), (2, b)):
                    until, leave = (np.asarray(v)[active] for v in hold[k:k + 2])
                    held = sa < until - 1e-13
                    kicked = (sa >= until - 1e-13) & (sa < until + _KICK)
                    u[held], u[kicked] = 0.0, w * leave[kicked]
                    nxt = np.where(held, until - sa, until + _KICK - sa)
                    h = np.where(held | kicked, np.minimum(free, nxt), h)
            hh = h[:, None]
            k1 = _rhs(xa, pa, a, b, v_e, v_p)
            k2 = _rhs(xa + 0.5 * hh * k1[0], pa + 0.5 * hh * k1[1], a, b, v_e, v_p)
            k3 = _rhs(xa + 0.5 * hh * k2[0], pa + 0.5 * hh * k2[1], a, b, v_e, v_p)
            k4 = _rhs(xa + hh * k3[0], pa + hh * k3[1], a, b, v_e, v_p)
            x[active] = xa + hh / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            p[active] = pa + hh / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            s[active] += h
        xs.append(x.copy())
        ps.append(p.copy())
    return np.array(xs), np.array(ps)


def _start(system, theta, psi):
    beta = float(system.beta)
    x0 = np.stack([beta * np.cos(theta), beta * np.sin(theta), psi], axis=1)
    p0 = np.stack([np.cos(theta), np.sin(theta), 0.0 * theta], axis=1)
    return x0, p0


def _hamiltonian0(system, theta, psi):
    return float(system.v_p) * np.cos(theta - psi) - float(system.v_e) * np.cos(theta)


def candidates(system, horizon: float | None = None, n: int = 240, n_s: int = 120,
               dt: float = 2e-3) -> BarrierSample:
    """All three sheets, before :func:`envelope` drops the parts beyond their crossings.

    Parameters
    ----------
    system : Air3D
        The game; the boundary of the usable part is ``psi = 0`` and ``psi = 2 th``
        only when ``v_e == v_p`` (checked).
    horizon : float, optional
        Time-to-go ``T`` (default: the system's horizon).
    n : int
        Samples of ``th`` (and of ``psi`` on the front and target sheets).
    n_s : int
        Times-to-go per characteristic of the barrier sheet.
    dt : float
        Largest integration step.

    Returns
    -------
    BarrierSample
    """
    if not np.isclose(system.v_e, system.v_p):
        raise ValueError("the usable part's boundary is psi = 0, 2 th only for v_e == v_p")
    horizon = float(system.horizon if horizon is None else horizon)
    # half-step offsets: never start on a singular arc (th in {0, pi}, psi = th)
    ang = -np.pi + (np.arange(n) + 0.5) * 2 * np.pi / n
    th, ps_ = (g.ravel() for g in np.meshgrid(ang, ang + 0.25 * np.pi / n, indexing="ij"))
    h0 = _hamiltonian0(system, th, ps_)
    usable = h0 < 0
    xf, pf = characteristics(*_start(system, th[usable], ps_[usable]), system, [horizon], dt)
    # the boundary of the usable part, both curves, each characteristic at n_s times
    th_b = np.concatenate([ang, ang])
    psi_b = np.concatenate([0.0 * ang, _wrap(2 * ang)])
    times = horizon * np.arange(1, n_s + 1) / n_s
    xb, pb = characteristics(*_start(system, th_b, psi_b), system, times, dt)
    xt, pt = _start(system, th[~usable], ps_[~usable])
    xsg, psg = _singular(system, horizon, ang, n_s, dt)
    points = np.concatenate([xf[0], xb.reshape(-1, 3), xt, xsg])
    normals = np.concatenate([pf[0], pb.reshape(-1, 3), pt, psg])
    kind = np.concatenate([np.zeros(len(xf[0]), int), np.ones(xb[:, :, 0].size, int),
                           np.full(len(xt), 2), np.full(len(xsg), 3)])
    points[:, 2] = _wrap(points[:, 2])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return BarrierSample(points, normals, kind)


def _singular(system, horizon, ang, n_s, dt):
    """Front points reached through singular arcs, at ``s = horizon``.

    The pursuer's arc (``p3 = dp3/ds = 0``, ``b = 0``: heading at the evader) starts
    from ``psi = th + pi``, the evader's (``sigma = p2 = 0``, ``a = 0``) from ``th = 0``,
    both from ``th = 0, psi = pi`` (head-on); each is left at every departure time
    ``horizon k / n_s`` (``k < n_s``) with either turn: a surface per family.
    """
    times = horizon * np.arange(n_s) / n_s
    none = np.full(1, -1.0)
    families = []  # (th, psi, until_e, until_p) before the product with the leaves
    th, u = (g.ravel() for g in np.meshgrid(ang, times, indexing="ij"))
    families.append((th, _wrap(th + np.pi), none, u))
    psi, u = (g.ravel() for g in np.meshgrid(ang, times, indexing="ij"))
    families.append((0.0 * psi, psi, u, none))
    ue, up = (g.ravel() for g in np.meshgrid(times, times, indexing="ij"))
    families.append((0.0 * ue, np.full(ue.shape, np.pi), ue, up))
    xs, ps = [], []
    for th, psi, until_e, until_p in families:
        m = len(th)
        single = (until_e < 0).all() or (until_p < 0).all()  # one player held: two leaves
        for le, lp in ((1, 1), (-1, -1)) if single else ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            hold = (np.broadcast_to(until_e, (m,)), np.full(m, le),
                    np.broadcast_to(until_p, (m,)), np.full(m, lp))
            x, p = characteristics(*_start(system, th, psi), system, [horizon], dt, hold)
            xs.append(x[0])
            ps.append(p[0])
    return np.concatenate(xs), np.concatenate(ps)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def envelope(sample: BarrierSample, values: np.ndarray, slope: np.ndarray,
             margin: float = 0.015, radius: float = 0.05, curvature: float = 20.0,
             tol: float = 2e-4, rounds: int = 3) -> BarrierSample:
    """The points of ``sample`` on the zero level: the parts beyond crossings dropped.

    Characteristics carry ``V = 0`` but are optimal only up to where they meet another
    sheet; beyond it they run inside the tube where the crossing is of min type and
    outside where it is of max type (the evader's and the pursuer's switches give
    both). Two tests, with a grid solution's ``V(., T)`` as the witness of the side:

    * far from the zero level: ``|values| >= margin`` (many times the grid's error);
    * near a crossing: ``P`` is more than the curvature allowance
      ``curvature |P - Q|**2 / 2 + tol`` off the tangent plane of a point ``Q`` within
      ``radius``, by ``s = n_Q . (P - Q)`` (``x3`` wrapped), so that ``P`` beyond the
      crossing would have ``V(P) = s |grad V|``: dropped when the grid value is nearer
      that than zero (``|values - s slope| < |s slope| / 2``). Repeated ``rounds``
      times, so that the points kept are tested against kept points only.

    The values of the points kept are exact (``V = 0``); only the choice near a
    crossing, where the grid cannot tell ``|s| slope`` below its error from zero,
    leans on the grid.

    Parameters
    ----------
    sample : BarrierSample
    values, slope : numpy.ndarray
        A grid solution's ``V(., T)`` and ``|grad V|`` at ``sample.points``.
    margin, radius, curvature, tol : float
        See above.
    rounds : int
        Passes of the crossing test.

    Returns
    -------
    BarrierSample
    """
    from scipy.spatial import cKDTree

    values, slope = np.asarray(values, float), np.asarray(slope, float)
    keep = np.abs(values) < margin
    pts, nrm = sample.points, sample.normals
    box = np.array([1e4, 1e4, 2 * np.pi])
    shifted = np.mod(pts + np.array([1e3, 1e3, np.pi]), box)  # the tree wants [0, box)
    for _ in range(rounds):
        idx = np.flatnonzero(keep)
        tree = cKDTree(shifted[idx], boxsize=box)
        drop = []
        for i, near in zip(idx, tree.query_ball_point(shifted[idx], radius)):
            near = idx[np.asarray(near, dtype=int)]
            d = pts[i] - pts[near]
            d[:, 2] = _wrap(d[:, 2])
            side = np.einsum("ij,ij->i", nrm[near], d)
            off = np.abs(side) - 0.5 * curvature * np.einsum("ij,ij->i", d, d) - tol
            if not np.any(off > 0):
                continue
            s = side[np.argmax(off)] * slope[i]
            if abs(values[i] - s) < 0.5 * abs(s):
                drop.append(i)
        if not drop:
            break
        keep[drop] = False
    return sample.subset(keep)


def thin(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of one point per cube of side ``spacing``: about uniform in area."""
    cells = np.floor(points / spacing).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return np.sort(first)


def grid_values(vf, points: np.ndarray, tau: float | None = None):
    """A grid solution's ``V(., tau)`` (default: its horizon) and ``|grad V|`` at ``points``.

    4-point Lagrange interpolation of the values and of their central differences.
    """
    from reachbench.evaluation.resolution.zero_level import _gradient, lagrange_at

    values = vf.at(vf.horizon if tau is None else tau)
    v = lagrange_at(values, vf.grid, points)
    g = np.stack([lagrange_at(d, vf.grid, points) for d in _gradient(values, vf.grid)], 1)
    return v, np.linalg.norm(g, axis=1)
