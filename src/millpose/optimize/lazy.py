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
  (:func:`settle_edges`);
* one alpha per point (free, or the DP of the alpha-step bound): a rail value's value with the
  check is settled from its column, every alpha at every point evaluated without the check
  (at 1 deg, 360 evaluations a point: about what checking 15-25 postures a point costs): each
  point's best alpha is checked (the points that collided most often first: a point that
  collides at every alpha makes the rail value infeasible after its own checks), the colliding
  ones become infinite
  and the next best are checked, in batches of 1, 2, 4, ..., until each point's best is free;
  with the step bound the DP's path is checked, then every posture that a path within a
  doubling gap of the optimum passes, until the optimal path is free (:class:`PointColumns`).
  The rail values are settled in the order of the search's values while these are at most the
  best settled value (a settle stops as soon as its value exceeds it); the search then refines
  every rail value that may be below it, and the loop repeats (:func:`settle_points`). The
  search's per-point refinement of a rail column is exact up to the value it was refined for
  and is refined again for a larger one. The DP's rail refinement settles its columns alike;
  the free per-point refinement keeps the check in the kernel over its small local tables.

The answer is the optimum of the table with the check in the kernel (``tests/test_lazy.py``
compares both on the paper job and the collision example, where the check changes every
structure's answer). Measured per point on ``tests/curvedjob.py`` (1 deg x 5 mm, refined,
``benchmarks/bench_search.py``, the machine shared, back to back at load average 3-4): 1,000
points 29.3 s against 87.1 s with the check in the kernel (1,000 postures checked and one column
settled, against every posture that passes the other constraints of 34 M); with the alpha-step
bound 64.0 s against 265.7 s (128 k checked, 22 columns settled, most of them by the rail
refinement); 5,000 points 129 s, what the search costs without the check.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from millpose.errormodel import Status, evaluate
from millpose.job import Job
from millpose.optimize.certified import CHUNK_POSTURES, TRIPLE_CHUNK, _Search, _subjob
from millpose.optimize.exact import _dp_path, _window_min

__all__ = ["CollisionCheck", "first_fitting", "best_cell", "settle_edges", "excluder",
           "PRE_CHECK_POINTS", "PointColumns", "settle_points"]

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

    def collides(self, points: np.ndarray, alpha: np.ndarray, rail_mm: float) -> np.ndarray:
        """``(K,)`` True where CL point ``points[k]`` collides at ``alpha[k]`` [rad] (one posture
        each, one rail value; a point may come more than once)."""
        out = np.zeros(points.size, dtype=bool)
        order = np.argsort(alpha, kind="stable")  # by alpha: the kernel's touch-off once per alpha
        for s in range(0, order.size, TRIPLE_CHUNK):
            k = order[s:s + TRIPLE_CHUNK]
            st = evaluate(_subjob(self.job, points[k]), alpha[k], rail_mm, joints=False).status
            out[k] = (st & _COLLISION) != 0
        np.add.at(self.hits, points[out], 1)
        self.postures += points.size
        return out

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


class PointColumns:
    """The per-point structures' value at one rail value with the collision check, exactly.

    The column (every alpha of the grid at every point) is evaluated on the job without the
    check (``free_job``); then, free per point: each point's best alpha is checked, the
    colliding ones become infinite and the points that collided take their next best, in
    batches of 1, 2, 4, ... alphas, until every point's best is free (or none is left); with the
    alpha-step bound (window ``w`` alpha steps): the DP's best path is checked, its colliding
    postures become infinite, and the DP runs again until its path is free. A posture that
    passes every other constraint is checked once per column. ``evaluations`` counts the
    postures of the columns (the checks count in ``check.postures``).
    """

    def __init__(self, check: CollisionCheck, free_job: Job, alpha: np.ndarray, *,
                 stiffness_only: bool, w: int | None, wrap: bool):
        self.check, self.job, self.alpha, self.so = check, free_job, alpha, stiffness_only
        self.w, self.wrap = w, wrap
        self.evaluations = 0

    def value(self, rail_mm: float, cap: float = np.inf) -> tuple[float, np.ndarray | None]:
        """``(F, ja)`` at ``rail_mm``: the mean objective with the check and each point's alpha
        index ``(n,)``; ``(inf, None)`` when a point collides (or fails) at every alpha; with
        ``cap`` (a mean objective): ``(lower bound above cap, None)`` as soon as the value is
        known to exceed it."""
        E = self._column(rail_mm)
        free = np.zeros(E.shape, dtype=bool)  # checked and free
        v, ja = self._free(E, free, rail_mm, cap)  # with the step bound: a lower bound
        if self.w is None or ja is None:
            return v, ja
        return self._path(E, free, rail_mm, cap)

    def _column(self, rail_mm: float) -> np.ndarray:
        """``(nA, n)`` the values without the check, inf where infeasible."""
        n = self.job.path.n
        E = np.empty((self.alpha.size, n))
        per = max(1, CHUNK_POSTURES // n)
        for s in range(0, self.alpha.size, per):
            ev = evaluate(self.job, self.alpha[s:s + per, None], rail_mm, joints=False)
            E[s:s + per] = np.where(ev.status != 0, np.inf,
                                    ev.a_k_mm if self.so else ev.error_mm)
        self.evaluations += E.size
        return E

    def _free(self, E: np.ndarray, free: np.ndarray, rail_mm: float, cap: float
              ) -> tuple[float, np.ndarray | None]:
        """Free per point: the points that collided most often first (where a point collides at
        every alpha, the value is infinite after that point's checks alone), then the others."""
        order = np.argsort(E, axis=0, kind="stable")  # (nA, n) each point's alphas, best first
        first = np.zeros(E.shape[1], dtype=np.int64)  # each point's first alpha not known to collide
        hot = np.argsort(-self.check.hits, kind="stable")[:PRE_CHECK_POINTS]
        hot = hot[self.check.hits[hot] > 0]
        rest = np.setdiff1d(np.arange(E.shape[1]), hot)
        for pending in (hot, rest):
            total = self._resolve(E, free, order, first, pending, rail_mm, cap)
            if not np.isfinite(total) or total > cap:
                return total, None
        return total, order[first, np.arange(E.shape[1])]

    def _resolve(self, E: np.ndarray, free: np.ndarray, order: np.ndarray, first: np.ndarray,
                 pending: np.ndarray, rail_mm: float, cap: float) -> float:
        """Rounds of checks of the ``pending`` points' first alphas (``order[first]``) in
        batches of 1, 2, 4, ... alphas, until each one's first is free or none is left, or the
        sum of the points' firsts (a lower bound of the value, mean) exceeds ``cap``; returns
        that sum."""
        nA, n = E.shape
        size = 1
        while True:
            total = float(E[order[first, np.arange(n)], np.arange(n)].sum()) / n
            if pending.size == 0 or not np.isfinite(total) or total > cap:
                return total
            at = first[pending][:, None] + np.arange(size)  # (P, size) positions in the order
            pts = np.broadcast_to(pending[:, None], at.shape)
            ja = order[np.minimum(at, nA - 1), pts]
            todo = (at < nA) & np.isfinite(E[ja, pts])  # (not finite: no alpha left there)
            hit = np.zeros(at.shape, dtype=bool)
            hit[todo] = self.check.collides(pts[todo], self.alpha[ja[todo]], rail_mm)
            E[ja[hit], pts[hit]] = np.inf
            ok = todo & ~hit
            free[ja[ok], pts[ok]] = True
            stop = ~hit  # free, or nothing left
            found = stop.any(axis=1)
            first[pending] = np.minimum(first[pending] + np.where(found, np.argmax(stop, axis=1), size),
                                        nA - 1)
            pending = pending[~found]
            size *= 2

    def _path(self, E: np.ndarray, free: np.ndarray, rail_mm: float, cap: float
              ) -> tuple[float, np.ndarray | None]:
        """With the step bound: rounds of the DP; each checks every posture that a path within
        ``gap`` of the DP's optimum passes (the optimal path's among them), ``gap`` 0 (the path
        alone: where the check changes nothing, one round), then doubling from 0.01 % of the
        optimum, until the optimal path is checked. A path no better than the last round's
        optimum plus its gap passes only checked postures: so few rounds."""
        assert self.w is not None
        n = E.shape[1]
        C = np.array(E.T)  # (n, nA) the DP's stage costs
        checked = np.array(free.T)  # checked and free (the colliding ones are infinite in C)
        cap_sum = cap * n * (1.0 + 1e-12) + 1e-9
        gap = None
        while True:
            total, idx = _dp_path(C, self.w, self.wrap)
            if not np.isfinite(total) or total > cap_sum:
                return total / n, None
            if checked[np.arange(n), idx].all():
                return total / n, idx
            gap = 0.0 if gap is None else 2.0 * gap if gap else 1e-4 * abs(total) + 1e-9
            i, a = np.nonzero(self._through(C, min(total + gap, cap_sum)) & ~checked)
            hit = self.check.collides(i, self.alpha[a], rail_mm)
            checked[i, a] = True
            C[i[hit], a[hit]] = np.inf

    def _through(self, C: np.ndarray, limit: float) -> np.ndarray:
        """``(n, nA)`` the postures that a path of value at most ``limit`` passes (forward plus
        backward DP values)."""
        assert self.w is not None
        fw, bw = np.empty_like(C), np.empty_like(C)
        fw[0], bw[-1] = C[0], C[-1]
        for i in range(1, C.shape[0]):
            fw[i] = C[i] + _window_min(fw[i - 1][:, None], self.w, self.wrap)[:, 0]
        for i in range(C.shape[0] - 2, -1, -1):
            bw[i] = C[i] + _window_min(bw[i + 1][:, None], self.w, self.wrap)[:, 0]
        finite = np.isfinite(C)
        with np.errstate(invalid="ignore"):
            return finite & (fw + bw - np.where(finite, C, 0.0) <= limit)


#: Rising values the per-point search refines below while every settled rail value is infinite
#: (the gap above the optimum without the check doubles from 1 % of it to 20 times it); then the
#: limit (every rail value that may be feasible).
POINT_STEPS = 12


def settle_points(search: _Search | None, columns: PointColumns, *, table: np.ndarray | None = None,
                  rail_mm: np.ndarray | None = None, limit_mm: float = np.inf
                  ) -> tuple[float, np.ndarray, int]:
    """The per-point structures' grid optimum with the collision check: ``(F, alpha per point,
    rail index)``, ``F`` inf when nothing is at most ``limit_mm`` (an incumbent).

    The search (run without the check) gives each rail value's value without it, ``V(l)``, a
    lower bound of its value with it; its table holds feasible values (upper bounds of ``V(l)``),
    and after ``search.run(below_mm=b)`` each is ``V(l)`` or ``V(l) > b``. The rail values are
    settled (:class:`PointColumns`) in the order of their table values while that is at most the
    best settled value (every one of them may beat it); then the search refines up to that value
    (in rising steps while none is finite: :func:`_thresholds`), once, as the best settled value
    only falls, and the loop repeats until nothing below it is left.

    Without a search, ``table (nL,)`` holds every rail value's ``V(l)`` (mean, the whole table
    streamed without the check) at ``rail_mm``, and the settling alone decides."""
    if search is not None:
        table, rail_mm = search.reducer.best, search.rail  # (nL,) mean (it refines in place)
    assert table is not None and rail_mm is not None
    state = np.zeros(table.size, dtype=np.int8)  # 0 open, 1 settled, 2 known above the cap
    value = np.full(table.size, np.inf)
    arg: dict[int, np.ndarray] = {}
    below = min(float(table.min()), limit_mm)  # the search for the optimum is exact up to it
    # each step refines the columns again (more of them): after a few, up to the limit at once
    steps = itertools.islice(_thresholds(_start(below, search), limit_mm), POINT_STEPS)
    alpha = columns.alpha
    while True:
        best = float(value.min())
        cap = min(best, limit_mm)
        open_ = np.where(state == 0, table, np.inf)
        l = int(np.argmin(open_))
        # (a table value is a feasible value: at most the cap, it may beat the best settled)
        if np.isfinite(open_[l]) and open_[l] <= cap * (1.0 + 1e-12) + 1e-12:
            v, ja = columns.value(float(rail_mm[l]), cap)
            if ja is None:
                state[l] = 2
            else:
                state[l], value[l], arg[l] = 1, v, ja
            continue
        if search is None or below >= cap:
            break
        below = cap if np.isfinite(best) else min(cap, next(steps, limit_mm))
        search.run(below_mm=below)
    l = int(np.argmin(value))
    if not np.isfinite(value[l]) or value[l] > limit_mm:
        return np.inf, np.zeros(columns.job.path.n), l
    return float(value[l]), alpha[arg[l]], l
