"""Collision as a lazy constraint of the certified search: rank without it, check the best.

One collision check of a posture (the two-level broad phase and the narrow phase of every
checked pair, :mod:`millpose.geometry.kernels`) costs 15 to 30 evaluations of everything else
(IK, limits, a_q, a_k): 3.4-7 us against 0.25 us on this project's 2-core machine, measured on
the paper preset's robot bodies with and without the elbow polytopes. The check changes which
postures are feasible, never their values. So the shared and per-edge searches run on the job
without it (their values and every other constraint as before) and enforce it on the nodes
and candidates:

* before the search computes a refined node's values, the node is checked at the
  :data:`PRE_CHECK_POINTS` points that collided most often so far (:func:`excluder`, the
  search's ``exclude`` hook); a node that collides there is infinite without its values;

* a candidate (one cell: a set of CL points at one alpha and one rail value) is checked point
  by point in stages of 1, 2, 4, ... points, the points that collided most often first, and is
  dropped at its first colliding stage. Where the arm folds onto itself, nearby cells collide
  at the same points, so most colliding cells cost one or two checks;
* shared alpha: the cells of the search's table in the order of their values, until one is
  free; then the search refines every cell whose bound is at most that value (in rising steps
  while none is free: :func:`_thresholds`), and the loop repeats until no cell comes in
  (:func:`best_cell`);
* one alpha per edge: at the best rail value, each edge's alphas in the order of their values
  until one is free (the colliding ones become infinite in the search's table); the best rail
  value is then exact; the search refines what may still beat it, and the loop repeats
  (:func:`settle_edges`).

The answer is the optimum of the table with the check in the kernel (``tests/test_lazy.py``
compares both on the paper job and the collision example). The per-point structures keep the
check in the kernel: there every posture is a candidate of its own.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from millpose.errormodel import Status, evaluate
from millpose.job import Job
from millpose.optimize.certified import _Search, _subjob

__all__ = ["CollisionCheck", "first_fitting", "best_cell", "settle_edges", "excluder",
           "PRE_CHECK_POINTS"]

_COLLISION = int(Status.COLLISION)


class CollisionCheck:
    """Whether sets of CL points collide at given (alpha, rail) candidates, hot points first.

    ``job`` is the job with its collision check on; ``postures`` counts the postures checked.
    """

    def __init__(self, job: Job):
        self.job = job
        self.hits = np.zeros(job.path.n, dtype=np.int64)  # collisions seen per point
        self.postures = 0

    def free(self, points: np.ndarray, alpha: np.ndarray, rail_mm: np.ndarray, *,
             max_points: int | None = None) -> np.ndarray:
        """``(K,)`` True where none of ``points`` collides at ``alpha (K,)`` (or one per point,
        ``(K, |points|)``) [rad], ``rail_mm (K,)`` (with ``max_points``: none of that many of them,
        the ones that collided most often).

        A posture that fails another constraint counts as free here (it is infeasible anyway:
        the kernel checks the bodies only where nothing cheaper failed)."""
        alive = np.ones(alpha.shape[0], dtype=bool)
        rank = self._order(points)[:max_points]  # positions in ``points``
        order = points[rank]
        s, size = 0, 1
        while s < order.size and alive.any():
            block = order[s:s + size]
            idx = np.flatnonzero(alive)
            a = alpha[idx][:, None] if alpha.ndim == 1 else alpha[idx][:, rank[s:s + size]]
            st = evaluate(_subjob(self.job, block), a, rail_mm[idx], joints=False).status
            hit = (st & _COLLISION) != 0  # (k, |block|)
            self.hits[block] += hit.sum(axis=0)
            self.postures += hit.size
            alive[idx[hit.any(axis=1)]] = False
            s, size = s + size, 2 * size
        return alive

    def _order(self, points: np.ndarray) -> np.ndarray:
        """The order in which to check ``points``, as positions in it: the point that collided
        most often, then the others that collided before, then the rest, each in the order of
        bisection along the path (a run of r colliding neighbours is met within about n / r
        checks)."""
        hits = self.hits[points]
        rank = np.empty(points.size)
        rank[_bisection(points.size)] = np.arange(points.size)
        rank[hits > 0] -= points.size  # the ones that collided before come first
        rank[int(np.argmax(hits))] = -2 * points.size - 1
        return np.argsort(rank, kind="stable")


def _bisection(n: int) -> np.ndarray:
    """0 .. n-1 in the order 0, n/2, n/4, 3n/4, ... (each index once)."""
    order, seen = [], np.zeros(n, dtype=bool)
    step = 1 << max(0, (n - 1).bit_length())
    while step >= 1:
        for k in range(0, n, step):
            if not seen[k]:
                seen[k] = True
                order.append(k)
        step //= 2
    return np.array(order, dtype=np.int64)


Check = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (a, l) indices (K,) -> (K,) bool

#: Points of a fine node checked before its values are computed (the ones that collided most
#: often): a node that collides there costs a check or two, one that does not costs at most this
#: many (its values and the other points are left to the candidates' check).
PRE_CHECK_POINTS = 3


def excluder(check: CollisionCheck, alpha: np.ndarray, rail: np.ndarray):
    """The search's ``exclude`` hook (:func:`~millpose.optimize.certified.certified_grid`): the
    fine nodes where one of the hottest points collides."""
    every = np.arange(check.job.path.n)

    def exclude(points: np.ndarray | None, ja: np.ndarray, ll: np.ndarray) -> np.ndarray:
        A, L = np.meshgrid(ja, ll, indexing="ij")
        ok = check.free(every if points is None else points, alpha[A.ravel()], rail[L.ravel()],
                        max_points=PRE_CHECK_POINTS)
        return ~ok.reshape(A.shape)

    return exclude


def _start(best_mm: float, search: _Search | None) -> float:
    """Where the rising thresholds start: the best refined value, or (when every refined cell
    was excluded) a feasible value of the coarse nodes without the check."""
    if np.isfinite(best_mm) or search is None:
        return best_mm
    return search._coarse_incumbent() / search.n


def _thresholds(start: float, limit: float):
    """Rising values to refine below when nothing refined fits: the gap above ``start`` (the
    best value without the check) doubles from 1 % of it; the last is ``limit``."""
    gap = 0.01 * max(abs(start), 1e-6) if np.isfinite(start) else np.inf
    while start + gap < limit:
        yield start + gap
        gap *= 2.0
    yield limit


def first_fitting(a: np.ndarray, l: np.ndarray, cheap: Check | None, dear: Check | None, *,
                  max_batch: int = 64) -> np.ndarray:
    """Candidates ``a, l (K,)`` in order of preference -> ``(K,) int8``: 1 fits, 0 does not,
    -1 not checked. ``cheap`` is applied to all, ``dear`` to the ones ``cheap`` passes, in order,
    in batches of 1, 2, 4, ... (at most ``max_batch``), stopping after the batch that holds the
    first fitting one: every candidate before the first fitting one is checked."""
    out = np.full(a.size, -1, dtype=np.int8)
    ok = np.ones(a.size, dtype=bool) if cheap is None else cheap(a, l)
    if dear is None:
        return ok.astype(np.int8)
    out[~ok] = 0
    todo = np.flatnonzero(ok)
    s, size = 0, 1
    while s < todo.size:
        b = todo[s:s + size]
        fit = dear(a[b], l[b])
        out[b] = fit
        if fit.any():
            break
        s, size = s + size, min(max_batch, 2 * size)
    return out


def best_cell(tot: np.ndarray, search: _Search | None, cheap: Check | None, dear: Check | None,
              *, limit_mm: float = np.inf, batch: int = 4096) -> tuple[int, int] | None:
    """The best cell of the shared table ``tot (nA, nL)`` (mean objective, inf where infeasible
    or not evaluated) that passes the checks, exact over the whole table: with a certified
    ``search`` (whose table holds only the cells it refined) every cell that may hold a value
    at most the one found is refined, in rising steps, until no cell comes in. ``limit_mm``:
    nothing above it is wanted (an incumbent); None when nothing fits."""
    checked = np.zeros(tot.shape, dtype=bool)
    fits = np.zeros(tot.shape, dtype=bool)
    steps = _thresholds(_start(float(tot.min()), search), limit_mm)
    below = -np.inf
    while True:
        found = _best_checked(tot, checked, fits, cheap, dear, batch)
        if search is None:
            return found
        value = float(tot[found]) if found is not None else np.inf
        if below < min(value, limit_mm):  # not yet certified up to the value found
            below = min(value, next(steps, limit_mm))
        before = search.info.evaluations
        search.run(below_mm=below)
        if search.info.evaluations == before and below >= min(value, limit_mm):
            return found


def _best_checked(tot: np.ndarray, checked: np.ndarray, fits: np.ndarray, cheap: Check | None,
                  dear: Check | None, batch: int) -> tuple[int, int] | None:
    order = np.argsort(tot, axis=None, kind="stable")
    order = order[np.isfinite(tot.ravel()[order])]
    s, size = 0, 16  # growing batches: the first cells often fit
    while s < order.size:
        a, l = np.unravel_index(order[s:s + size], tot.shape)
        s, size = s + size, min(batch, 2 * size)
        fresh = np.flatnonzero(~checked[a, l])
        if fresh.size:
            r = first_fitting(a[fresh], l[fresh], cheap, dear)
            done = fresh[r >= 0]
            checked[a[done], l[done]] = True
            fits[a[done], l[done]] = r[r >= 0] == 1
        ok = fits[a, l]
        if ok.any():
            k = int(np.argmax(ok))
            return int(a[k]), int(l[k])
    return None


def settle_edges(search: _Search, check: CollisionCheck, members: list[np.ndarray],
                 alpha: np.ndarray, rail: np.ndarray, *, limit_mm: float = np.inf) -> None:
    """Make the per-edge table of ``search`` exact under the collision check where it decides:
    cells that collide become infinite until, at the best rail value, every edge's best alpha
    is free, and nothing the search has not refined can beat it (see the module docstring)."""
    table = search.reducer.per_group  # (m, nA, nL) sums over each edge's points
    free = np.zeros(table.shape, dtype=bool)  # checked and free
    steps = _thresholds(_start(float(table.min(axis=1).sum(axis=0).min()) / search.n, search),
                        limit_mm)
    below = -np.inf
    while True:
        best = table.min(axis=1).sum(axis=0)
        l = int(np.argmin(best))
        value = float(best[l]) / search.n
        if np.isfinite(value):
            a_best = np.argmin(table[:, :, l], axis=1)
            pending = [g for g in range(len(members)) if not free[g, a_best[g], l]]
            for g in pending:
                _settle(table, free, check, members[g], g, l, alpha, rail)
            if pending:
                continue
        if below < min(value, limit_mm):
            below = min(value, next(steps, limit_mm))
        before = search.info.evaluations
        search.run(below_mm=below)
        if search.info.evaluations == before and below >= min(value, limit_mm):
            return


def _settle(table: np.ndarray, free: np.ndarray, check: CollisionCheck, points: np.ndarray,
            g: int, l: int, alpha: np.ndarray, rail: np.ndarray) -> None:
    """Edge ``g`` at rail index ``l``: its alphas best first until one is free; the colliding
    ones before it become infinite."""
    col = table[g, :, l]
    order = np.argsort(col, kind="stable")
    order = order[np.isfinite(col[order]) & ~free[g, order, l]]
    s, size = 0, 4
    while s < order.size:
        a = order[s:s + size]
        ok = check.free(points, alpha[a], np.full(a.size, rail[l]))
        free[g, a[ok], l] = True
        table[g, a[~ok], l] = np.inf
        if ok.any():
            return
        s, size = s + size, 2 * size
