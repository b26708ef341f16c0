"""Exact solver at grid resolution, then a bounded continuous refinement.

Eq. 5 separates by point: ``F = (1/n) sum_i (|a_q,i| + |a_k,i|)`` and each term depends
only on ``(alpha_i, L)``. So one table ``E[a, l, i]`` over an alpha grid x rail grid x
points (infinite where point i is infeasible) gives, for every rail value, the exact
optimum of each decision structure:

* shared alpha: ``min_a sum_i E[a, l, i]``;
* one alpha per group: ``sum_g min_a sum_{i in g} E[a, l, i]``;
* one alpha per point: ``sum_i min_a E[a, l, i]``, or, with a bound on the change of
  alpha between neighbours, dynamic programming along the path with a sliding-window
  minimum (``scipy.ndimage.minimum_filter1d``).

The best rail value on the grid is the global optimum at grid resolution: no random
restarts. A bounded local refinement (``scipy.optimize``) then polishes it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
from scipy.ndimage import minimum_filter1d
from scipy.optimize import minimize_scalar

from millpose.errormodel import STATUS_NAMES, Status, evaluate
from millpose.exceptions import InfeasibleError, InputError
from millpose.optimize.problem import PostureProblem, Solution

__all__ = ["PointTable", "point_table", "solve_exact", "solve_exact_grid", "solve_grid",
           "solve_table", "infeasibility_report", "MAX_TABLE_BYTES"]

TABLE_BYTES_PER_POSTURE = 9  # |a_q| + |a_k| and a_k as float32, status as uint8
MAX_TABLE_BYTES = 4e9  # a third of the 24 GB machines this project runs on


@dataclasses.dataclass
class PointTable:
    """Per-point error terms over an alpha x rail grid.

    alpha : (nA,) [rad];  rail_mm : (nL,) [mm]
    err : (nA, nL, n) float32, |a_q| + |a_k| [mm], inf where infeasible
    ak : (nA, nL, n) float32, a_k [mm], inf where infeasible
    status : (nA, nL, n) uint8 status bits
    """

    alpha: np.ndarray
    rail_mm: np.ndarray
    err: np.ndarray
    ak: np.ndarray
    status: np.ndarray

    @property
    def evaluations(self) -> int:
        return int(self.err.size)


def point_table(problem: PostureProblem, alpha: np.ndarray, rail_mm: np.ndarray, *,
                chunk_postures: int = 1 << 21,
                progress: Callable[[float], None] | None = None) -> PointTable:
    """Evaluate every point at every (alpha, L) of the grids, in chunks of rail values."""
    job = problem.job
    n = job.path.n
    nA, nL = alpha.size, rail_mm.size
    size = nA * nL * n * TABLE_BYTES_PER_POSTURE
    if size > MAX_TABLE_BYTES:
        raise InputError(
            f"the exact solver's table would take {size / 1e9:.1f} GB ({nA} alphas x {nL} rail "
            f"values x {n} points); use a coarser --alpha-step-deg / --rail-step-mm, or "
            "--method ga")
    err = np.empty((nA, nL, n), dtype=np.float32)
    ak = np.empty((nA, nL, n), dtype=np.float32)
    status = np.empty((nA, nL, n), dtype=np.uint8)
    per = max(1, chunk_postures // (nA * n))
    for s in range(0, nL, per):
        e = min(nL, s + per)
        ev = evaluate(job, alpha[:, None, None], rail_mm[None, s:e], joints=False)  # (nA, c, n)
        bad = ev.status != 0
        err[:, s:e] = np.where(bad, np.inf, ev.error_mm)
        ak[:, s:e] = np.where(bad, np.inf, ev.a_k_mm)
        status[:, s:e] = ev.status
        if progress:
            progress(e / nL)
    return PointTable(alpha, rail_mm, err, ak, status)


def _window(problem: PostureProblem, step: float) -> int | None:
    if problem.max_alpha_step_rad is None or problem.grouping != "point":
        return None
    return int(np.floor(problem.max_alpha_step_rad / step + 1e-9))


def _full_circle(problem: PostureProblem, alpha: np.ndarray) -> bool:
    step = alpha[1] - alpha[0] if alpha.size > 1 else 2 * np.pi
    return abs((alpha[-1] + step) - alpha[0] - 2 * np.pi) < 1e-9


def _dp(cost: np.ndarray, w: int, wrap: bool) -> np.ndarray:
    """Forward DP along the points: ``cost (n, nA, nL)`` -> value of the last stage (nA, nL)."""
    V = cost[0].astype(np.float64)
    for i in range(1, cost.shape[0]):
        V = cost[i] + _window_min(V, w, wrap)
    return V


def _window_min(V: np.ndarray, w: int, wrap: bool) -> np.ndarray:
    if wrap:
        return minimum_filter1d(V, size=2 * w + 1, axis=0, mode="wrap")
    return minimum_filter1d(V, size=2 * w + 1, axis=0, mode="constant", cval=np.inf)


def _dp_path(cost: np.ndarray, w: int, wrap: bool) -> tuple[float, np.ndarray]:
    """DP with backtracking for one rail value: ``cost (n, nA)`` -> (total, alpha indices)."""
    n, nA = cost.shape
    Vs = np.empty((n, nA))
    Vs[0] = cost[0]
    for i in range(1, n):
        Vs[i] = cost[i] + _window_min(Vs[i - 1][:, None], w, wrap)[:, 0]
    idx = np.empty(n, dtype=int)
    idx[-1] = int(np.argmin(Vs[-1]))
    for i in range(n - 2, -1, -1):
        cand = np.arange(idx[i + 1] - w, idx[i + 1] + w + 1)
        if wrap:
            cand %= nA
        else:
            cand = cand[(cand >= 0) & (cand < nA)]
        idx[i] = int(cand[np.argmin(Vs[i][cand])])
    return float(Vs[-1][idx[-1]]), idx


class _Stats:
    """Per-point feasibility counts over the searched grid, for the infeasibility report."""

    def __init__(self, n: int):
        self.ever_ok = np.zeros(n, dtype=bool)
        self.counts = {name: np.zeros(n, dtype=np.int64) for name in STATUS_NAMES}
        self.cells = 0

    def add(self, status: np.ndarray) -> None:  # (nA, c, n)
        # one pass: how often each status byte occurs at each point, then the bits from it
        n = status.shape[-1]
        flat = status.reshape(-1, n)
        hist = np.bincount((flat.astype(np.intp) * n + np.arange(n)).ravel(),
                           minlength=(int(flat.max(initial=0)) + 1) * n).reshape(-1, n)
        # hist: (status value, point)
        self.ever_ok |= hist[0] > 0
        values = np.arange(hist.shape[0])
        unreachable = (values & Status.UNREACHABLE) != 0
        for name, bit in STATUS_NAMES.items():
            hit = (values & bit) != 0
            if bit != Status.UNREACHABLE:  # an unreachable posture's joints are a stretched guess
                hit &= ~unreachable
            self.counts[name] += hist[hit].sum(axis=0)
        self.cells += status.shape[0] * status.shape[1]


class _Reducer:
    """Exact grid optimum of one decision structure, fed chunk by chunk over the rail grid.

    Memory is bounded by the grid of alpha x rail (x groups), never by the number of points
    times the grid, except for one per-point column kept for the DP's backtracking.
    """

    def __init__(self, problem: PostureProblem, alpha: np.ndarray, n_rail: int):
        self.problem, self.alpha, self.nL = problem, alpha, n_rail
        self.n = problem.job.path.n
        g = problem.grouping
        nA = alpha.size
        if g == "shared":
            self.tot = np.full((nA, n_rail), np.inf)
        elif g == "edge":
            self.per_group = np.full((problem.n_groups, nA, n_rail), np.inf)
        else:
            self.w = _window(problem, alpha[1] - alpha[0] if alpha.size > 1 else 1.0)
            self.wrap = _full_circle(problem, alpha)
            self.best = np.full(n_rail, np.inf)
            if self.w is None:
                self.arg = np.zeros((n_rail, self.n), dtype=np.int64)
            else:
                self.column: np.ndarray | None = None  # E[:, l_best, :] for the backtracking

    def add(self, s: int, E: np.ndarray) -> None:
        """``E (nA, c, n)``: per-point values at rails_mm ``s .. s + c - 1``, inf if infeasible."""
        e = s + E.shape[1]
        g = self.problem.grouping
        if g == "shared":
            self.tot[:, s:e] = E.sum(axis=2, dtype=np.float64) / self.n
        elif g == "edge":
            groups = self.problem.group_of_point
            for k in range(self.problem.n_groups):
                self.per_group[k, :, s:e] = E[:, :, groups == k].sum(axis=2, dtype=np.float64)
        elif self.w is None:
            self.best[s:e] = E.min(axis=0).sum(axis=1, dtype=np.float64) / self.n
            self.arg[s:e] = np.argmin(E, axis=0)
        else:
            V = _dp(np.moveaxis(E, 2, 0), self.w, self.wrap).min(axis=0) / self.n  # (c,)
            k = int(np.argmin(V))
            if self.column is None or V[k] < self.best.min():
                self.column = np.array(E[:, k, :], dtype=np.float64)
            self.best[s:e] = V

    def result(self) -> tuple[float, np.ndarray, int]:
        """(objective [mm], alpha per group [rad], rail index)."""
        alpha, g = self.alpha, self.problem.grouping
        if g == "shared":
            a, l = (int(v) for v in np.unravel_index(np.argmin(self.tot), self.tot.shape))
            return float(self.tot[a, l]), np.array([alpha[a]]), l
        if g == "edge":
            best = self.per_group.min(axis=1).sum(axis=0)  # (nL,)
            l = int(np.argmin(best))
            return float(best[l] / self.n), alpha[np.argmin(self.per_group[:, :, l], axis=1)], l
        l = int(np.argmin(self.best))
        if self.w is None:
            return float(self.best[l]), alpha[self.arg[l]], l
        if self.column is None or not np.isfinite(self.best[l]):
            return float("inf"), np.zeros(self.n), l
        total, idx = _dp_path(self.column.T, self.w, self.wrap)
        return float(total / self.n), alpha[idx], l


def solve_table(problem: PostureProblem, table: PointTable, *, stiffness_only: bool = False
                ) -> tuple[float, np.ndarray, int]:
    """Exact optimum on a stored table: (objective [mm], alpha per group [rad], rail index)."""
    reducer = _Reducer(problem, table.alpha, table.rail_mm.size)
    reducer.add(0, table.ak if stiffness_only else table.err)
    return reducer.result()


def solve_grid(problem: PostureProblem, alpha: np.ndarray, rail_mm: np.ndarray, *,
               stiffness_only: bool = False, chunk_postures: int = 1 << 21,
               progress: Callable[[float], None] | None = None
               ) -> tuple[float, np.ndarray, int, _Reducer, _Stats]:
    """Exact grid optimum without storing the per-point table (memory bounded).

    Returns (objective, alpha per group, rail index, the reducer, the feasibility stats).
    """
    job = problem.job
    n = job.path.n
    reducer, stats = _Reducer(problem, alpha, rail_mm.size), _Stats(n)
    per = max(1, chunk_postures // (alpha.size * n))
    for s in range(0, rail_mm.size, per):
        e = min(rail_mm.size, s + per)
        ev = evaluate(job, alpha[:, None, None], rail_mm[None, s:e], joints=False)  # (nA, c, n)
        val = ev.a_k_mm if stiffness_only else ev.error_mm
        reducer.add(s, np.where(ev.status != 0, np.inf, val))
        stats.add(ev.status)
        if progress:
            progress(e / rail_mm.size)
    obj, alpha_g, l = reducer.result()
    return obj, alpha_g, l, reducer, stats


def _local_table(problem: PostureProblem, center: np.ndarray, offsets: np.ndarray,
                 rails_mm: np.ndarray, stiffness_only: bool) -> np.ndarray:
    """``E[k, l, i]`` at ``alpha_i = center_i + offsets[k]`` and ``rails_mm[l]``.

    Infinite where the posture is infeasible or alpha leaves the search range (a
    full-circle range has no edge).
    """
    job = problem.job
    alpha = center[None, :] + offsets[:, None]  # (K, n)
    ev = evaluate(job, alpha[:, None, :], rails_mm[None, :], joints=False)  # (K, R, n)
    e = ev.a_k_mm if stiffness_only else ev.error_mm
    E = np.where(ev.status != 0, np.inf, e)
    lo, hi = problem.alpha_range_rad
    if not problem.search.full_circle:
        E[((alpha < lo - 1e-12) | (alpha > hi + 1e-12))[:, None, :].repeat(E.shape[1], 1)] = np.inf
    return E


def _in_range(problem: PostureProblem, alpha: np.ndarray) -> np.ndarray:
    """Alpha mapped into a full-circle search range ``[lo, lo + 2 pi)``; unchanged otherwise."""
    lo = problem.alpha_range_rad[0]
    if problem.search.full_circle:
        return lo + np.mod(alpha - lo, 2 * np.pi)
    return alpha


Accept = Callable[[np.ndarray], np.ndarray] | None  # X (B, n_var) -> (B,) bool: keeps a constraint


def _zoom_refine(problem: PostureProblem, x0: np.ndarray, f0: float, step_a: float,
                 step_l: float, stiffness_only: bool, *, points: int = 9, shrink: float = 4.0,
                 levels: int = 8, accept: Accept = None) -> tuple[np.ndarray, float, int]:
    """Shrinking local grids around the incumbent, each solved exactly for the structure.

    The incumbent is on every local grid (odd point counts), so the objective never
    increases; each level divides the resolution by ``shrink``. With ``accept`` (a constraint
    the table does not hold, e.g. the wrist sweep), a level takes its best candidate that
    ``accept`` passes (the better ones in order, up to ``ACCEPT_TRIES``), or none.
    """
    groups = problem.group_of_point
    m = problem.n_groups
    x, f = x0.copy(), f0
    evals = 0
    da, dl = step_a, step_l
    for _ in range(levels):
        offsets = np.linspace(-da, da, points)
        lo = max(problem.rail_bounds_mm[0], x[-1] - dl)
        hi = min(problem.rail_bounds_mm[1], x[-1] + dl)
        rails_mm = np.unique(np.append(np.linspace(lo, hi, points), x[-1]))
        E = _local_table(problem, x[:-1][groups], offsets, rails_mm, stiffness_only)
        evals += E.size
        n = E.shape[2]
        per_group = np.stack([E[:, :, groups == g].sum(axis=2) for g in range(m)])  # (m, K, R)
        if problem.grouping == "shared":
            vals = per_group[0].ravel() / n  # (K * R,)
            ks_all = np.unravel_index(np.arange(vals.size), per_group[0].shape)
            cand = [(vals[c], np.array([ks_all[0][c]]), int(ks_all[1][c])) for c in range(vals.size)]
        else:
            tot = per_group.min(axis=1).sum(axis=0)  # (R,)
            ks = np.argmin(per_group, axis=1)  # (m, R)
            cand = [(tot[l] / n, ks[:, l], l) for l in range(tot.size)]
        cand = sorted((c for c in cand if np.isfinite(c[0]) and c[0] < f), key=lambda c: c[0])
        cand = cand[:ACCEPT_TRIES] if accept is not None else cand[:1]
        if cand:
            X = np.stack([np.append(x[:-1] + offsets[k], rails_mm[l]) for _, k, l in cand])
            c = 0 if accept is None else _first_accepted(X, accept)
            if c >= 0:
                x, f = X[c], float(cand[c][0])
        da /= shrink
        dl /= shrink
    return x, f, evals


ACCEPT_TRIES = 128  # candidates of a refinement level checked against ``accept``, best first


def _first_accepted(X: np.ndarray, accept: Callable[[np.ndarray], np.ndarray]) -> int:
    """The first row of ``X`` that ``accept`` passes (-1: none), checked in batches of 1, 2, 4,
    ... so that a first good candidate costs one check."""
    s, size = 0, 1
    while s < len(X):
        ok = accept(X[s:s + size])
        if ok.any():
            return s + int(np.argmax(ok))
        s, size = s + size, 2 * size
    return -1


Column = Callable[[float], tuple[float, "np.ndarray | None"]]  # L -> (F, alpha indices or None)


def _refine(problem: PostureProblem, x0: np.ndarray, f0: float, step_a: float, step_l: float,
            stiffness_only: bool, alpha_grid: np.ndarray, accept: Accept = None,
            column: Column | None = None) -> tuple[np.ndarray, float, int]:
    """Local refinement around the grid optimum; never returns a worse or infeasible x, nor
    one that ``accept`` refuses. ``column``: with the alpha-step bound, the DP's value and path
    at a rail value (default: its column evaluated on the job, with every check in the kernel)."""
    w = _window(problem, alpha_grid[1] - alpha_grid[0] if alpha_grid.size > 1 else 1.0)
    if w is None:
        return _zoom_refine(problem, x0, f0, step_a, step_l, stiffness_only, accept=accept)
    # with a bound on the alpha step, alpha stays on its grid (the DP is exact there);
    # refine the rail value with a bounded scalar search over the DP optimum
    wrap = _full_circle(problem, alpha_grid)

    def f_rail(L: float) -> tuple[float, np.ndarray | None]:
        if column is not None:
            val, ja = column(L)
            return val, None if ja is None else alpha_grid[ja]
        e = _local_table(problem, np.zeros(problem.job.path.n), alpha_grid, np.array([L]),
                         stiffness_only)[:, 0, :]  # (nA, n)
        tot, idx = _dp_path(e.T.astype(np.float64), w, wrap)
        return tot / e.shape[1], alpha_grid[idx]

    lo = max(problem.rail_bounds_mm[0], x0[-1] - step_l)
    hi = min(problem.rail_bounds_mm[1], x0[-1] + step_l)
    if hi <= lo:
        return x0, f0, 0
    res = minimize_scalar(lambda L: f_rail(L)[0], bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-3})
    evals = int(res.nfev + 1) * alpha_grid.size * problem.job.path.n
    val, a = f_rail(float(res.x))
    if a is None or not np.isfinite(val):
        return x0, f0, evals
    x = np.append(a, res.x)
    if val < f0 and (accept is None or bool(accept(x[None])[0])):
        return x, val, evals
    return x0, f0, evals


def _finish(problem: PostureProblem, obj: float, alpha_g: np.ndarray, rail_value: float,
            alpha: np.ndarray, rail_mm: np.ndarray, evals: int, stats: _Stats, refine: bool,
            stiffness_only: bool, t0: float, accept: Accept = None) -> Solution:
    if not np.isfinite(obj):
        raise InfeasibleError(infeasibility_report(problem, stats))
    x0 = np.append(alpha_g, rail_value)
    x, val = x0, obj
    if refine:
        step_a = alpha[1] - alpha[0] if alpha.size > 1 else np.deg2rad(1.0)
        step_l = rail_mm[1] - rail_mm[0] if rail_mm.size > 1 else 1.0
        x, val, e = _refine(problem, x0, obj, step_a, step_l, stiffness_only, alpha, accept)
        evals += e
    return Solution(alpha_group=_in_range(problem, np.asarray(x[:-1], dtype=float)),
                    rail_mm=float(x[-1]), objective_mm=float(val),
                    evaluations=evals, wall_time_s=time.perf_counter() - t0, grid_objective_mm=obj,
                    evaluations_exhaustive=alpha.size * rail_mm.size * problem.job.path.n)


def solve_exact(problem: PostureProblem, table: PointTable, *, stiffness_only: bool = False,
                refine: bool = True) -> Solution:
    """The exact grid optimum of the problem's structure on a stored table, optionally refined."""
    t0 = time.perf_counter()
    obj, alpha_g, l = solve_table(problem, table, stiffness_only=stiffness_only)
    stats = _Stats(problem.job.path.n)
    stats.add(table.status)
    return _finish(problem, obj, alpha_g, table.rail_mm[l], table.alpha, table.rail_mm,
                   table.evaluations, stats, refine, stiffness_only, t0)


def solve_exact_grid(problem: PostureProblem, alpha: np.ndarray, rail_mm: np.ndarray, *,
                     stiffness_only: bool = False, refine: bool = True,
                     progress: Callable[[float], None] | None = None
                     ) -> tuple[Solution, _Reducer]:
    """:func:`solve_exact` streamed over the rail grid: memory bounded at any resolution."""
    t0 = time.perf_counter()
    obj, alpha_g, l, reducer, stats = solve_grid(problem, alpha, rail_mm,
                                                 stiffness_only=stiffness_only, progress=progress)
    evals = alpha.size * rail_mm.size * problem.job.path.n
    sol = _finish(problem, obj, alpha_g, rail_mm[l], alpha, rail_mm, evals, stats, refine,
                  stiffness_only, t0)
    return sol, reducer


def infeasibility_report(problem: PostureProblem, stats: _Stats) -> str:
    """One line saying which points fail which constraint over the searched grid."""
    never = np.flatnonzero(~stats.ever_ok)
    names = problem.job.path.group_names
    grp = problem.job.path.group
    parts = []
    for i in never[:3]:
        shares = ", ".join(f"{name} {100 * stats.counts[name][i] / stats.cells:.0f}%"
                           for name in STATUS_NAMES if stats.counts[name][i])
        parts.append(f"point {i + 1} ({names[grp[i]]}): {shares}")
    cfg = problem.job.configuration
    if parts:
        more = f" and {never.size - 3} more" if never.size > 3 else ""
        return (f"no feasible posture in configuration {cfg}: {never.size} point(s) are infeasible "
                f"at every searched (alpha, L): " + "; ".join(parts) + more)
    return (f"no feasible posture in configuration {cfg} for grouping '{problem.grouping}': every "
            "point is feasible somewhere, but no candidate of this structure serves all points at "
            "once (try a finer grouping, another configuration, or a wider rail range)")
