"""Certified coarse-to-fine search: the exhaustive table's optimum from a part of the table.

The exhaustive solver (:func:`millpose.optimize.exact.solve_grid`) evaluates every point at
every ``(alpha_j, L_l)`` of the final grid. This one evaluates the points at a coarse subset of
those grid nodes (every ``sA``-th alpha, every ``sL``-th rail value), bounds from below what
each point's error can be anywhere inside each coarse cell, and evaluates at final resolution
only the cells (per point, per group or for the whole path) whose lower bound can still beat
the best feasible value found, best first. A cell is the set of final-grid nodes between four
coarse nodes.

What is guaranteed
------------------
The answer is the optimum of the exhaustive table at the final resolution (same objective,
same cell up to exact ties), for every structure (shared, per group, per point, per point with
the DP of the alpha-step bound), provided the lower bounds hold. A point's value is a fixed
function of smooth parts (``paper``: sum of |a_q|, |a_k|; ``depth``: |a_q + a_k|; ``in_plane``,
``norm``: the norm of the components of e_q + e_k; stiffness only: a_k). Over a cell, each part
differs from the bilinear interpolant of its corner values by at most ``(w_alpha^2 M_alpha +
w_rail^2 M_rail) / 8`` (``w`` the cell's widths, ``M`` bounds on its second derivatives), and
the interpolant is a convex combination of the corners; that gives the point's lower bound
(:func:`_bound`). Then per cell and point:

* ``+inf`` where the point (or, in ``touch_off`` mode, the touch-off posture) is out of reach
  everywhere in the cell. This one is rigorous: the wrist centre moves at most ``rho_u |d alpha|
  + |d L|`` (``rho_u`` its distance from the spindle axis), the distance that decides reach in
  the OPW solution is 1-Lipschitz in the wrist centre, and the cell is dropped only when that
  distance misses the reachable annulus at every corner by more than this motion;
* ``+inf`` where axis 2 or 3 is outside its limits everywhere in the cell (:class:`_JointGaps`,
  rigorous too: the same wrist-centre bound through the OPW solution's elbow and shoulder
  angles). On the curved test job it drops a configuration that breaks the limits everywhere
  from 13.8 M postures to its coarse nodes (1.15 M); and ``--configuration auto`` rejects a
  configuration with a point out of reach in every cell before evaluating anything (once
  another configuration gave an incumbent);
* the floor (0 for an error measure, ``-inf`` for the signed stiffness-only term) where any
  corner is irregular (out of reach, or ``|q5| < 10 deg``: near the wrist singularity the IK's
  axes 4 and 6 jump, and the error with them) or where the cell may come within ``EDGE_MM``
  (30 mm) of the outer edge of the reach (as the elbow straightens the error bends much faster
  than the coarse nodes show);
* otherwise the bound above (the kernel computes the error of an infeasible posture too, so
  joint limits and the clearance do not enter it: they only make the true value infinite).

The curvature bounds are measured, not derived: ``SAFETY`` (3) times the largest second
difference of that part of that point between neighbouring regular coarse nodes, over the whole
grid. **Assumption:** where the search bounds cells, no part bends faster than that, and
``|q5|`` changes by less than 10 deg inside a coarse cell. The search re-checks the first part
on every cell it refines (second differences between neighbouring final-grid nodes there):
where one is larger, it raises the bound to ``SAFETY`` times it and re-examines the cells it
had dropped. ``tests/test_certified.py`` checks the assumption over the whole 1 deg x 5 mm
table of the paper job and of a curved held-out-like job (largest ratio seen: 1.8 of the
coarse second differences, against the factor 3), and compares the answer with the exhaustive
search for every structure.

How: the per-group structures (shared, edge) bound 2-D cells per group and refine, rail column
by column in the order of their bounds, the cells that can still beat the incumbent (the best
coarse node to begin with: the coarse nodes are final-grid nodes, their exact sums go to the
table as they are). A cell to refine is first split into 2 x 2 sub-cells: its 5 middle nodes
are evaluated, and each sub-cell is bounded as a cell is, from its own corners, widths and
reach; only the sub-cells whose bound can still beat the incumbent are then evaluated at final
resolution (the a-posteriori check covers the 3 x 3 grid and the evaluated nodes). With one
alpha per group, a group's cell or sub-cell is refined only where its bound is also below the
group's best value in the table (each group is first evaluated at its best coarse alpha along
the column) and, with the other groups' lower bounds there, below the incumbent. The
per-point structures evaluate, per rail value of a column, each point at a seed alpha (its best
coarse node; free: then its best alpha at the rail value before), which bounds the point's
minimum from above; the point's live alpha cells are those whose 2-D bound is below that (free)
or whose best path through them can beat the incumbent (DP with the alpha-step bound, forward and
backward over the cells' bounds). The live cells' coarse nodes are evaluated at the rail value,
which bounds them along alpha only, and the cells still below the point's best value (free) or
whose best path can still beat the incumbent (DP) are refined. An alpha that most points need is
evaluated for all of them as one row (``ROW_SHARE``).

Memory: the coarse components of every point in ``float32`` (with their flags about
``(4 C + 2)`` bytes per coarse node and 2 per coarse cell: about 44 kB per point at the default
1 deg x 5 mm), the node values reduced as the structure needs them, the final grid's
per-structure sums (as the exhaustive solver keeps), and float64 temporaries of one block of
points (``BLOCK_POINTS``) or one kernel call (``CHUNK_POSTURES``) at a time; the per-point
structures hold one rail value of the table (``n x alphas``). Never ``n x`` the grid.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from scipy.ndimage import minimum_filter1d

from millpose.errormodel import Status, evaluate
from millpose.exceptions import InfeasibleError
from millpose.job import Job
from millpose.optimize.exact import _dp, _full_circle, _Reducer, _Stats, _window
from millpose.optimize.problem import PostureProblem
from millpose.robot.kinematics import kernel_limits, opw_geometry
from millpose.toolpath import ToolPath
from millpose.transforms import inv

__all__ = ["certified_grid", "CertifiedStats", "coarse_strides", "SAFETY",
           "COARSE_STRIDES"]

SAFETY = 3.0  # curvature bound = SAFETY x the largest second difference seen
COARSE_STRIDES = (4, 8)  # final-grid steps per coarse cell: alpha, rail (1 deg x 5 mm -> 4 x 40)
REGULAR_Q5_RAD = math.radians(10.0)  # corners closer to the wrist singularity bound nothing
CHUNK_POSTURES = 1 << 20  # postures per kernel call (memory bound)
TRIPLE_CHUNK = 1 << 18  # single postures per kernel call (each holds its own CL frame)
ROW_SHARE = 0.75  # an alpha that this share of the points needs is evaluated for all of them
BLOCK_POINTS = 128  # points per block of the bounds' float64 temporaries (memory bound)
_REACH_MARGIN_MM = 1e-3  # a cell is out of reach only if it misses the annulus by more
# Cells closer than this to the outer edge of the reach bound nothing: as the elbow straightens
# the joints (and the error) bend faster than the coarse nodes show. Measured on the whole
# 1 deg x 5 mm tables of tests/curvedjob.py (every 15th point) and the paper job (every 3rd),
# fine second differences against the coarse grid's largest: 44x within 5 mm of the edge, 6.6x
# at 5-10 mm, 4.1x at 10-20 mm, 2.3x at 20-30 mm, 1.95x at 30-50 mm and 1.8x beyond (SAFETY is
# 3x). 30 mm instead of 50 mm drops 18 % of the curved job's postures (per point, shared).
EDGE_MM = 30.0
_IRREGULAR = int(Status.UNREACHABLE | Status.WRIST_SINGULARITY)
# fine nodes known infeasible: (points or None, alpha indices, rail indices) -> (|ja|, |ll|) bool
Exclude = Callable[[np.ndarray | None, np.ndarray, np.ndarray], np.ndarray]


@dataclasses.dataclass
class CertifiedStats:
    """What the certified search did: postures evaluated against the exhaustive table."""

    evaluations: int = 0  # postures evaluated (coarse nodes + refined cells)
    evaluations_exhaustive: int = 0  # the exhaustive table: alphas x rails x points
    coarse_cells: int = 0  # coarse cells (x units: 1, groups, or points)
    refined_cells: int = 0  # of those, evaluated at final resolution
    bound_raised: int = 0  # times a refined cell showed a faster change than assumed

    @property
    def evaluations_saved(self) -> int:
        return self.evaluations_exhaustive - self.evaluations

    def to_document(self) -> dict:
        return {"evaluations": self.evaluations, "evaluations_exhaustive": self.evaluations_exhaustive,
                "evaluations_saved": self.evaluations_saved, "coarse_cells": self.coarse_cells,
                "refined_cells": self.refined_cells, "bound_raised": self.bound_raised}


def coarse_strides(n_alpha: int, n_rail: int, strides: tuple[int, int] = COARSE_STRIDES
                   ) -> tuple[int, int]:
    """Coarse cells along alpha and the rail for a final grid of ``n_alpha x n_rail`` nodes."""
    sa, sl = strides
    return max(1, round(n_alpha / sa)), max(1, round((n_rail - 1) / sl))


def _nodes(n: int, cells: int, wrap: bool) -> np.ndarray:
    """Fine indices of the coarse nodes: ``cells`` cells of (nearly) equal width; with ``wrap``
    the last cell closes on node 0 (a full circle), and the returned array ends with ``n``."""
    if n == 1:
        return np.array([0, 0]) if not wrap else np.array([0, 1])
    top = n if wrap else n - 1
    cells = min(cells, top)
    return np.unique(np.round(np.linspace(0, top, cells + 1)).astype(int))


def _subjob(job: Job, idx: np.ndarray) -> Job:
    """The job on the CL points ``idx`` only (each keeps its wrench)."""
    path = ToolPath(job.path.T_work_cl[idx], np.zeros(idx.size, dtype=int), ("part",),
                    source=job.path.source)
    return job.replace(path=path, wrench_cl=job.wrench_cl[idx])


def _components(ev, job: Job, stiffness_only: bool) -> np.ndarray:
    """The smooth parts of a point's value, ``(..., C)``: the value is a fixed function of them
    (see :func:`_bound`) that is not smooth where one of them is 0."""
    if stiffness_only:
        return ev.a_k_mm[..., None]
    m = job.error_measure
    if m == "paper":
        return np.stack([ev.a_q_mm, ev.a_k_mm], axis=-1)
    if m == "depth":
        return (ev.a_q_mm + ev.a_k_mm)[..., None]
    total = ev.error_q_mm + ev.error_k_mm
    return total[..., :2] if m == "in_plane" else total


def _values(job: Job, alpha: np.ndarray, rail: np.ndarray, stiffness_only: bool, *,
            joints: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Raw per-point values (the error measure, or a_k), status, components and joints of
    candidates ``alpha (..., 1)``, ``rail (...)``: arrays ``(..., n)`` (and ``(..., n, C)``,
    ``(..., n, 6)``)."""
    vectors = not stiffness_only and job.error_measure in ("in_plane", "norm")
    ev = evaluate(job, alpha, rail, joints=joints, vectors=vectors)
    v = ev.a_k_mm if stiffness_only else ev.error_mm
    return v, ev.status, _components(ev, job, stiffness_only), ev.q


def _bound(corners: np.ndarray, eps: np.ndarray, kind: str) -> np.ndarray:
    """Lower bound of the value over a cell from its corners' components ``(4, ..., C)`` and
    the bound ``eps (..., C)`` on each component's distance from its bilinear interpolant.

    The interpolant is a convex combination of the corners, so: ``signed`` (the value is the
    component) min - eps; ``abs`` (the value is sum |component|) per component, 0 if the corners
    differ in sign, else min |corner| - eps; ``norm`` (the value is the norm of the components)
    the smallest projection of a corner on the corners' mean direction, minus |eps|.
    """
    if kind == "signed":
        return corners.min(axis=0)[..., 0] - eps[..., 0]
    if kind == "abs":
        same = (corners > 0).all(axis=0) | (corners < 0).all(axis=0)
        lb = np.where(same, np.maximum(0.0, np.abs(corners).min(axis=0) - eps), 0.0)
        return lb.sum(axis=-1)
    mean = corners.mean(axis=0)
    u = mean / np.maximum(np.linalg.norm(mean, axis=-1, keepdims=True), 1e-300)
    proj = (corners * u[None]).sum(axis=-1).min(axis=0)
    return np.maximum(0.0, proj - np.linalg.norm(eps, axis=-1))


def _reach_distance(job: Job, T_work_cl: np.ndarray, alpha: np.ndarray, rail: np.ndarray
                    ) -> tuple[np.ndarray, float]:
    """Distance from axis 2 to the wrist centre in the arm plane (what decides reach in the OPW
    solution), at ``alpha (A,)`` x ``rail (R,)`` x points ``T_work_cl (m, 4, 4)`` -> ``(A, R, m)``,
    and ``rho_u``, the wrist centre's distance from the spindle axis [mm]."""
    g = opw_geometry(job.robot)
    T_tool_flange = inv(job.tool.T_flange_tool)
    u = T_tool_flange[:3, :3] @ np.array([0.0, 0.0, -g.c4]) + T_tool_flange[:3, 3]
    ca, sa = np.cos(alpha)[:, None, None], np.sin(alpha)[:, None, None]
    T_base_cl = job.cell.T_base_work(rail)[:, None] @ T_work_cl[None]  # (R, m, 4, 4)
    R, p = T_base_cl[..., :3, :3], T_base_cl[..., :3, 3]
    # the wrist centre R (Rz(alpha) u) + p = cos(alpha) P + sin(alpha) Q + S, per base axis
    P = R[..., 0] * u[0] + R[..., 1] * u[1]  # (R, m, 3)
    Q = R[..., 0] * u[1] - R[..., 1] * u[0]
    S = R[..., 2] * u[2] + p
    w0, w1, w2 = (ca * P[..., k] + sa * Q[..., k] + S[..., k] for k in range(3))  # (A, R, m)
    rho = np.hypot(w0, w1)
    x1 = -rho if (job.configuration >> 2) & 1 else rho
    d = np.hypot(x1 - g.a1, g.sin_gamma_2 * (w2 - g.c1))
    return d, float(np.hypot(u[0], u[1]))


class _NodeValues:
    """The coarse nodes' values reduced as the structure needs them, rail chunk by rail chunk:
    per node the sum over the points (shared) or over each group (edge), per rail node each
    point's best coarse alpha (per point) or the DP over the coarse alphas (with the step
    bound). Coarse alpha sequences within the step bound are final-grid sequences too, so every
    value here is a feasible value of the final table."""

    def __init__(self, problem: PostureProblem, a_nodes: np.ndarray, n_alpha: int, n_rail_nodes: int,
                 wrap: bool, da: float):
        self.grouping, self.wrap = problem.grouping, wrap
        self.groups, self.n_groups = problem.group_of_point, problem.n_groups
        self.w = _window(problem, da)
        self.wc = 0 if self.w is None else self.w // int(np.diff(a_nodes).max())
        g = self.grouping
        shape = ((1, n_alpha, n_rail_nodes) if g == "shared" else
                 (self.n_groups, n_alpha, n_rail_nodes) if g == "edge" else (1, 1, n_rail_nodes))
        self.sums = np.full(shape, np.inf)

    def add(self, s: int, V: np.ndarray) -> None:
        """``V (nAe, c, n)``: the values of the rail nodes ``s .. s + c - 1``, inf if infeasible."""
        e = s + V.shape[1]
        g = self.grouping
        if g == "shared":
            self.sums[0, :, s:e] = V.sum(axis=2)
        elif g == "edge":
            for k in range(self.n_groups):
                self.sums[k, :, s:e] = V[:, :, self.groups == k].sum(axis=2)
        elif self.w is None:
            self.sums[0, 0, s:e] = V.min(axis=0).sum(axis=1)
        else:
            self.sums[0, 0, s:e] = _dp(np.moveaxis(V, 2, 0), self.wc, self.wrap).min(axis=0)

    def best(self) -> float:
        """The best of these values (sum units)."""
        if self.grouping == "edge":
            return float(self.sums.min(axis=1).sum(axis=0).min())
        return float(self.sums.min())


@dataclasses.dataclass
class _Coarse:
    """The coarse stage of one problem: node components of every point, their curvature, the
    cells' reach, and the node values as the structure needs them (``nAe`` evaluated alpha
    nodes: on a full circle the closing node is node 0)."""

    a_nodes: np.ndarray  # fine alpha indices of the nodes (ending with nA on a full circle)
    l_nodes: np.ndarray  # fine rail indices of the nodes
    comp: np.ndarray  # (nAe, nLn, n, C) float32 the smooth components at the nodes
    regular: np.ndarray  # (nAe, nLn, n) bool
    feasible: np.ndarray  # (nAe, nLn, n) bool
    out_of_reach: np.ndarray  # (nAb, nLb, n) bool: certainly out of reach in the cell
    near_edge: np.ndarray  # (nAb, nLb, n) bool: the cell may come within EDGE_MM of the reach edge
    out_of_limits: np.ndarray  # (nAb, nLb, n) bool: a joint outside its limits in the whole cell
    infeasible: np.ndarray  # (nAb, nLb, n) bool: out of reach or out of limits
    curv_a: np.ndarray  # (n, C) largest second difference seen [value / rad^2]
    curv_l: np.ndarray  # (n, C) [value / mm^2]
    nodes: _NodeValues
    evaluations: int

    @property
    def corner(self) -> np.ndarray:
        """Index into the evaluated alpha nodes of each node position ``(nAb + 1,)``."""
        return np.arange(self.a_nodes.size) % self.comp.shape[0]


def _coarse(problem: PostureProblem, alpha: np.ndarray, rail: np.ndarray, stiffness_only: bool,
            cells: tuple[int, int], stats: _Stats, *, reachable: bool = False) -> _Coarse:
    """The coarse stage. With ``reachable``, first raise :class:`~millpose.exceptions.
    InfeasibleError` (without evaluating anything) when a point is out of reach in every cell
    (rigorous: the wrist-centre bound)."""
    job, n = problem.job, problem.job.path.n
    wrap = _full_circle(problem, alpha)
    a_nodes = _nodes(alpha.size, cells[0], wrap)
    l_nodes = _nodes(rail.size, cells[1], False)
    out, edge = _out_of_reach(problem, alpha, rail, a_nodes, l_nodes)
    if reachable:
        far = np.flatnonzero(out.all(axis=(0, 1)))
        if far.size:
            raise InfeasibleError(f"configuration {job.configuration}: CL point {far[0] + 1} is out "
                                  "of reach at every alpha and rail position")
    a_eval = a_nodes[:-1] if wrap else a_nodes
    nAn, nLn = a_eval.size, l_nodes.size
    da = (alpha[1] - alpha[0]) if alpha.size > 1 else 1.0
    dl = (rail[1] - rail[0]) if rail.size > 1 else 1.0
    nodes = _NodeValues(problem, a_nodes, nAn, nLn, wrap, da)
    comp: np.ndarray | None = None
    regular = np.empty((nAn, nLn, n), dtype=bool)
    feasible = np.empty((nAn, nLn, n), dtype=bool)
    limits = _JointGaps(job, (nAn, nLn, n))
    per = max(1, CHUNK_POSTURES // (nAn * n))
    for s in range(0, nLn, per):
        e = min(nLn, s + per)
        v, st, cp, q = _values(job, alpha[a_eval][:, None, None], rail[l_nodes[s:e]][None, :],
                               stiffness_only, joints=True)
        assert q is not None
        if comp is None:
            comp = np.empty((nAn, nLn, n, cp.shape[-1]), dtype=np.float32)
        comp[:, s:e] = cp
        regular[:, s:e] = ((st & _IRREGULAR) == 0) & (np.abs(q[..., 4]) >= REGULAR_Q5_RAD)
        feasible[:, s:e] = st == 0
        limits.add(s, q)
        nodes.add(s, np.where(st == 0, v, np.inf))
        stats.add(st)
    assert comp is not None
    curv_a = _curvature(comp, regular, a_eval * da, 0, wrap, alpha.size * da)
    curv_l = _curvature(comp, regular, l_nodes * dl, 1, False, 0.0)
    lim = limits.cells(job, alpha[a_nodes % alpha.size], rail[l_nodes], np.diff(a_nodes) * da,
                       np.diff(rail[l_nodes]))
    return _Coarse(a_nodes, l_nodes, comp, regular, feasible, out, edge, lim, out | lim, curv_a,
                   curv_l, nodes, nAn * nLn * n)


class _JointGaps:
    """Cells where axis 2 or 3 is outside its limits everywhere, by the wrist-centre bound
    (rigorous, near the reach edge too: no assumption).

    Per node, the distance of ``q2`` and of ``q3`` (with ``axis3_coupled``: ``q2 + q3``) from
    its limits on the circle (0 inside; whole-turn shifts included, as the kernel's
    :func:`~millpose.robot.kernels.fit_limits` tries them), kept as uint8 in whole degrees,
    rounded down; the distance is 1-Lipschitz in the joint's angle. Every posture of a cell is
    within half the cell's widths of one of its corners, where the wrist centre is at most ``m
    = (rho_u w_a + w_l) / 2`` away. In the OPW solution (``ik_branch``) ``q3`` is a monotonic
    function of the distance ``d`` from axis 2 to the wrist centre (the elbow's law of
    cosines), and ``q2`` the direction of the wrist centre seen from axis 2 (which turns by at
    most ``asin(m / d)``) minus the angle ``psi(d)`` between the lower arm and that direction.
    So near a corner each joint stays within its corner value plus those changes over ``d +-
    m``. The cell is out where, at each of its four corners, the point is in reach and some
    joint's distance from its limits exceeds its change there.
    """

    def __init__(self, job: Job, shape: tuple[int, int, int]):
        lim = kernel_limits(job.robot)
        span = lim.hi - lim.lo
        self.joints = [j for j in (1, 2) if span[j] < 2.0 * math.pi - 1e-9]
        self.coupled = bool(lim.axis3_coupled)
        self.centre = ((lim.lo + lim.hi) / 2.0)[self.joints]
        self.half = (span / 2.0)[self.joints]
        self.gap = np.zeros(shape + (len(self.joints),), dtype=np.uint8)  # [deg], rounded down

    def add(self, s: int, q: np.ndarray) -> None:
        """Rail nodes ``s ..`` of the grid: joints ``q (nAe, c, n, 6)``."""
        if not self.joints:
            return
        v = q[..., self.joints]
        if self.coupled and 2 in self.joints:
            v[..., self.joints.index(2)] += q[..., 1]
        v -= self.centre - math.pi  # in place: the distance past the limits on the circle [deg]
        np.remainder(v, 2.0 * math.pi, out=v)
        v -= math.pi
        np.abs(v, out=v)
        v -= self.half
        v *= 180.0 / math.pi
        np.clip(v, 0.0, 255.0, out=v)
        self.gap[:, s:s + v.shape[1]] = v.astype(np.uint8)  # rounded down (v >= 0)

    def cells(self, job: Job, a_all: np.ndarray, rl: np.ndarray, wa: np.ndarray, wl: np.ndarray
              ) -> np.ndarray:
        """``(nAb, nLb, n)``: out of the limits in the whole cell, for nodes ``a_all x rl`` (node
        positions: on a full circle the last is the first) and the cells' widths."""
        out = np.zeros((wa.size, wl.size, job.path.n), dtype=bool)
        if not self.joints:
            return out
        g = opw_geometry(job.robot)
        inner, outer = abs(g.c2 - g.r), g.c2 + g.r
        corner = np.arange(a_all.size) % self.gap.shape[0]
        crit = math.sqrt(g.c2 ** 2 - g.r ** 2) if g.c2 > g.r else -1.0  # psi's extremum in d

        def psi(d: np.ndarray) -> np.ndarray:  # the angle at axis 2 between the lower arm and d
            return np.arccos(np.clip((d * d + g.c2 ** 2 - g.r ** 2) / (2.0 * g.c2 * np.maximum(d, 1e-9)),
                                     -1.0, 1.0))

        def chi(d: np.ndarray) -> np.ndarray:  # the elbow angle
            return np.arccos(np.clip((d * d - g.c2 ** 2 - g.r ** 2) / (2.0 * g.c2 * g.r), -1.0, 1.0))

        for s in range(0, job.path.n, BLOCK_POINTS):
            pts = slice(s, min(job.path.n, s + BLOCK_POINTS))
            gap = self.gap[corner, :, pts]  # (nAb + 1, nLn, m, J)
            hit = np.asarray(gap.any(axis=-1))  # the corners that may be out
            if not (hit[:-1, :-1] & hit[1:, :-1] & hit[:-1, 1:] & hit[1:, 1:]).any():
                continue
            d, rho_u = _reach_distance(job, job.path.T_work_cl[pts], a_all, rl)  # (nAb + 1, nLn, m)
            d = d[hit]
            m = float((rho_u * wa.max() + wl.max()) / 2.0) + _REACH_MARGIN_MM  # any cell's
            lo, hi = np.clip(d - m, inner, outer), np.clip(d + m, inner, outer)
            p_lo, p_hi = psi(lo), psi(hi)
            w_psi = np.abs(p_hi - p_lo)
            if crit > 0.0:
                p_c = float(psi(np.array([crit]))[0])
                w_psi = np.where((lo < crit) & (crit < hi),
                                 np.maximum(p_hi, p_lo) - np.minimum(np.minimum(p_hi, p_lo), p_c), w_psi)
            turn = np.where(m < d, np.arcsin(np.minimum(1.0, m / np.maximum(d, 1e-9))), np.inf)
            w_q2 = turn + w_psi
            w_q3 = np.abs(chi(hi) - chi(lo)) + (w_q2 if self.coupled else 0.0)  # (q2 + q3 coupled)
            g_hit = np.radians(gap[hit])  # (k, J)
            out_k = np.zeros(d.shape, dtype=bool)
            for k, j in enumerate(self.joints):
                out_k |= g_hit[:, k] > (w_q2 if j == 1 else w_q3)
            hit[hit] = out_k & (d > inner + _REACH_MARGIN_MM) & (d < outer - _REACH_MARGIN_MM)
            out[:, :, pts] = hit[:-1, :-1] & hit[1:, :-1] & hit[:-1, 1:] & hit[1:, 1:]
        return out


def _curvature(comp: np.ndarray, regular: np.ndarray, x: np.ndarray, axis: int, wrap: bool,
               period: float) -> np.ndarray:
    """Largest |second difference| of each point's components along ``axis`` (nodes at ``x``)
    over triples of regular nodes: ``(n, C)``; in blocks of points (float64 temporaries of one
    block only)."""
    n = comp.shape[2]
    out = np.zeros((n, comp.shape[3]))
    for s in range(0, n, BLOCK_POINTS):
        out[s:s + BLOCK_POINTS] = _curvature_block(comp[:, :, s:s + BLOCK_POINTS],
                                                   regular[:, :, s:s + BLOCK_POINTS], x, axis, wrap, period)
    return out


def _curvature_block(comp: np.ndarray, regular: np.ndarray, x: np.ndarray, axis: int, wrap: bool,
                     period: float) -> np.ndarray:
    c = np.moveaxis(comp.astype(np.float64), axis, 0)  # (K, other, m, C)
    r = np.moveaxis(regular, axis, 0)
    if wrap:
        c = np.concatenate([c[-1:], c, c[:1]])
        r = np.concatenate([r[-1:], r, r[:1]])
        x = np.concatenate([[x[-1] - period], x, [x[0] + period]])
    if c.shape[0] < 3:
        return np.zeros(comp.shape[2:])
    h1, h2 = np.diff(x)[:-1], np.diff(x)[1:]
    shape = (-1,) + (1,) * (c.ndim - 1)
    h1, h2 = np.maximum(h1, 1e-300).reshape(shape), np.maximum(h2, 1e-300).reshape(shape)
    d2 = 2.0 * ((c[2:] - c[1:-1]) / h2 - (c[1:-1] - c[:-2]) / h1) / (h1 + h2)
    ok = (r[2:] & r[1:-1] & r[:-2])[..., None]
    return np.where(ok, np.abs(d2), 0.0).max(axis=(0, 1))


def _out_of_reach(problem: PostureProblem, alpha: np.ndarray, rail: np.ndarray,
                  a_nodes: np.ndarray, l_nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(nAb, nLb, n)`` twice: the point (or the touch-off posture) is out of reach in the
    whole cell, and the cell may come within ``EDGE_MM`` of the outer edge of the reach; both
    by the wrist-centre bound (rigorous, see the module docstring)."""
    a_all = alpha[a_nodes % alpha.size]
    a_w = np.diff(a_nodes) * ((alpha[1] - alpha[0]) if alpha.size > 1 else 0.0)
    l_w = np.diff(rail[l_nodes]) if l_nodes.size > 1 else np.zeros(1)
    rl = rail[l_nodes]

    def corners(d: np.ndarray) -> np.ndarray:
        return np.stack([d[:-1, :-1], d[1:, :-1], d[:-1, 1:], d[1:, 1:]])

    return _reach_cells(problem, a_all, rl, a_w, l_w, corners)


def _reach_cells(problem: PostureProblem, a_all: np.ndarray, rl: np.ndarray, a_w: np.ndarray,
                 l_w: np.ndarray, corners: Callable[[np.ndarray], np.ndarray]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Out of reach / near the edge per cell, for nodes ``a_all x rl`` and cell widths."""
    job = problem.job
    g = opw_geometry(job.robot)
    outer, inner = g.c2 + g.r, abs(g.c2 - g.r)

    def cells(T_work_cl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = (a_w.size, l_w.size, T_work_cl.shape[0])
        out, edge = np.zeros(shape, dtype=bool), np.zeros(shape, dtype=bool)
        per = max(1, CHUNK_POSTURES // (a_all.size * rl.size))
        for s in range(0, T_work_cl.shape[0], per):
            d, rho_u = _reach_distance(job, T_work_cl[s:s + per], a_all, rl)
            motion = (rho_u * a_w[:, None] + l_w[None, :]) / 2.0  # (nAb, nLb)
            c = corners(d)
            lo, hi = c.min(axis=0), c.max(axis=0)
            m = motion[..., None] + _REACH_MARGIN_MM
            out[..., s:s + per] = (lo - m > outer) | (hi + m < inner)
            edge[..., s:s + per] = hi + m > outer - EDGE_MM
        return out, edge

    out, edge = cells(job.path.T_work_cl)
    if job.a_q_reference == "touch_off":  # the touch-off posture: the tool on the work frame
        o, e = cells(np.eye(4)[None])
        out, edge = out | o, edge | e
    return out, edge


def _lsum(x: np.ndarray, axis: int) -> np.ndarray:
    """Sum of lower bounds: +inf where any term is +inf (a certainly infeasible point), even
    when another is -inf (the floor of a signed value)."""
    with np.errstate(invalid="ignore"):
        return np.where(np.isposinf(x).any(axis=axis), np.inf, x.sum(axis=axis))


def _ok(through: np.ndarray, best_sum: float) -> np.ndarray:
    """Cells whose bound may still beat ``best_sum`` (never a certainly infeasible one)."""
    with np.errstate(invalid="ignore"):
        return (through <= best_sum) & ~np.isposinf(through)


class _Search:
    """Best-first refinement of the coarse cells of one structure."""

    def __init__(self, problem: PostureProblem, alpha: np.ndarray, rail: np.ndarray,
                 stiffness_only: bool, coarse: _Coarse, stats: _Stats, incumbent: float,
                 exclude: Exclude | None = None):
        self.p, self.alpha, self.rail, self.so, self.c = problem, alpha, rail, stiffness_only, coarse
        self.exclude = exclude  # fine nodes known infeasible before their values are computed
        self.stats = stats
        self.n = problem.job.path.n
        self.nA, self.nL = alpha.size, rail.size
        self.floor = -np.inf if stiffness_only else 0.0
        self.reducer = _Reducer(problem, alpha, rail.size)
        self.info = CertifiedStats(evaluations=coarse.evaluations,
                                   evaluations_exhaustive=self.nA * self.nL * self.n)
        self.da = (alpha[1] - alpha[0]) if alpha.size > 1 else 0.0
        self.dl = (rail[1] - rail[0]) if rail.size > 1 else 0.0
        self.M_a = SAFETY * coarse.curv_a  # (n, C) bounds on the second derivatives
        self.M_l = SAFETY * coarse.curv_l
        job = problem.job
        self.kind = ("signed" if stiffness_only else "abs" if job.error_measure in ("paper", "depth")
                     else "norm")
        self.incumbent = incumbent  # a bound from outside (another configuration) [mean]
        g = problem.grouping
        self.groups = problem.group_of_point
        if g == "edge":
            self.members = [np.flatnonzero(self.groups == k) for k in range(problem.n_groups)]
        self.w = _window(problem, self.da if alpha.size > 1 else 1.0)
        self.wrap = _full_circle(problem, alpha)
        self.done = np.zeros((coarse.a_nodes.size - 1, coarse.l_nodes.size - 1, self._units()),
                             dtype=bool)  # refined (cell, unit)
        nb = coarse.a_nodes.size - 1
        if self.w is not None:
            min_width = max(1, int(np.diff(coarse.a_nodes).min()))
            self.w_cells = min(nb, 1 + self.w // min_width)
        # per column, what the structure needs of the per-point cell bounds (recomputed after a
        # raised bound): the unit sums (nLb, nAb, units) and the column's bound (nLb,), sum units
        self._col: np.ndarray | None = None
        self._col_bound = np.zeros(0)
        # the per-group structures' sub-cells (2 x 2 per cell): unit sums of their bounds (set
        # when the cell is split) and whether their nodes are in the table
        units = 0 if g == "point" else self.done.shape[2]
        self.sub_lb = np.full(self.done.shape[:2] + (4, units), -np.inf)
        self.sub_done = np.zeros(self.sub_lb.shape, dtype=bool)
        self._enumerate = False  # run(below_mm=...): every cell below a value, not the optimum
        self._point_done = np.full(coarse.l_nodes.size - 1, -np.inf)  # per point: refined below

    # -- bounds ---------------------------------------------------------------------------
    def _units(self) -> int:
        g = self.p.grouping
        return 1 if g == "shared" else self.p.n_groups if g == "edge" else self.n

    def _cell_bounds(self, pts: slice, cols: slice = slice(None)) -> np.ndarray:
        """Lower bounds of the points ``pts`` in the coarse cells of the rail columns ``cols``
        (a step-1 slice): ``(columns, nAb, m)`` (sum units)."""
        c = self.c
        k = c.corner
        cols = slice(*cols.indices(c.l_nodes.size - 1)[:2])
        nodes = slice(cols.start, cols.stop + 1)
        v, r = c.comp[k, nodes, pts], c.regular[k, nodes, pts]
        corners = np.stack([v[:-1, :-1], v[1:, :-1], v[:-1, 1:], v[1:, 1:]]).astype(np.float64)
        reg = r[:-1, :-1] & r[1:, :-1] & r[:-1, 1:] & r[1:, 1:] & ~c.near_edge[:, cols, pts]
        wa = np.diff(c.a_nodes) * self.da  # (nAb,)
        wl = np.diff(self.rail[c.l_nodes[nodes]])  # (columns,)
        # bilinear interpolation error: (w_a^2 max|f_aa| + w_l^2 max|f_ll|) / 8; plus the
        # float32 storage of the corner values
        eps = (self.M_a[pts][None, None] * (wa ** 2)[:, None, None, None]
               + self.M_l[pts][None, None] * (wl ** 2)[None, :, None, None]) / 8.0
        eps = eps + 1e-6 * (1.0 + np.abs(corners).max(axis=0))
        lb = _bound(corners, eps, self.kind)  # (nAb, nLb, m)
        lb = np.where(reg, np.maximum(lb, self.floor), self.floor)
        lb = np.where(c.infeasible[:, cols, pts], np.inf, lb)
        return np.moveaxis(lb, 1, 0)

    def _columns(self) -> None:
        """The per-column summaries of the cell bounds, point block by point block: per unit
        sums (shared, edge), the sum of each point's smallest bound (per point), the DP over the
        points (with the alpha-step bound)."""
        nLb, nAb = self.c.l_nodes.size - 1, self.c.a_nodes.size - 1
        g = self.p.grouping
        units = 1 if g == "shared" else self.p.n_groups if g == "edge" else 1
        total = np.zeros((nLb, nAb, units))  # finite parts (and -inf) of the sums
        posinf = np.zeros((nLb, nAb, units), dtype=bool)  # a certainly infeasible point
        fw = None
        for s in range(0, self.n, BLOCK_POINTS):
            pts = slice(s, min(self.n, s + BLOCK_POINTS))
            lb = self._cell_bounds(pts)
            if g == "point" and self.w is not None:
                fw = self._dp_forward(lb, fw)
                continue
            if g == "point":
                lb = lb.min(axis=1, keepdims=True)  # each point's smallest bound in the column
            if g == "edge":
                grp = self.groups[pts]
                parts = [lb[:, :, grp == k] for k in range(units)]
            else:
                parts = [lb]
            for k, part in enumerate(parts):
                inf = np.isposinf(part)
                posinf[..., k] |= inf.any(axis=2)
                total[..., k] += np.where(inf, 0.0, part).sum(axis=2)
        if fw is not None:
            self._col = fw[..., None]
            self._col_bound = fw.min(axis=1)
            return
        col = np.where(posinf, np.inf, total)
        self._col = col
        if g == "shared":
            self._col_bound = col[..., 0].min(axis=1)
        elif g == "edge":
            self._col_bound = _lsum(col.min(axis=1), axis=1)
        else:
            self._col_bound = col[:, 0, 0]

    def _dp_forward(self, lb: np.ndarray, fw: np.ndarray | None) -> np.ndarray:
        """The forward DP of the cell bounds over the points of ``lb (nLb, nAb, m)``, every
        column at once, from the state ``fw (nLb, nAb)`` of the points before (None: none)."""
        size = 2 * self.w_cells + 1
        mode = {"mode": "wrap"} if self.wrap else {"mode": "constant", "cval": np.inf}
        for i in range(lb.shape[2]):
            fw = lb[:, :, i] if fw is None else lb[:, :, i] + minimum_filter1d(fw, size, axis=1, **mode)
        assert fw is not None
        return fw

    def _needed(self, kl: int, best_sum: float) -> tuple[float, np.ndarray]:
        """Column lower bound (sum units) and the cells that may hold a better answer:
        ``(nAb, units)`` bool (for the per-point structures: all of them, or none)."""
        if self._col is None:
            self._columns()
        assert self._col is not None
        bound = float(self._col_bound[kl])
        g = self.p.grouping
        if g == "shared":
            return bound, _ok(self._col[kl], best_sum)
        if g == "edge":
            G = self._col[kl]  # (nAb, groups)
            with np.errstate(invalid="ignore"):
                return bound, _ok(G + (bound - G.min(axis=0))[None, :], best_sum)
        return bound, np.full(self.done.shape[::2], bool(_ok(np.array(bound), best_sum)))

    def _dp_bounds(self, lb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward and backward DP of the cell bounds over the cells' window: ``lb (nAb, ..., n)``
        -> two arrays of its shape."""
        size = 2 * self.w_cells + 1
        mode = {"mode": "wrap"} if self.wrap else {"mode": "constant", "cval": np.inf}
        fw = np.empty_like(lb)
        bw = np.empty_like(lb)
        fw[..., 0] = lb[..., 0]
        for i in range(1, self.n):
            fw[..., i] = lb[..., i] + minimum_filter1d(fw[..., i - 1], size, axis=0, **mode)
        bw[..., -1] = lb[..., -1]
        for i in range(self.n - 2, -1, -1):
            bw[..., i] = lb[..., i] + minimum_filter1d(bw[..., i + 1], size, axis=0, **mode)
        return fw, bw

    # -- evaluation at final resolution ---------------------------------------------------
    def _fine(self, kl: int) -> np.ndarray:
        """Fine rail indices owned by column ``kl`` (the last column owns its end)."""
        ln = self.c.l_nodes
        stop = ln[kl + 1] + 1 if kl + 1 == ln.size - 1 else ln[kl + 1]
        return np.arange(ln[kl], stop)

    def _alphas(self, cells: np.ndarray) -> np.ndarray:
        """Fine alpha indices owned by the coarse cells ``cells`` (indices of alpha cells)."""
        an = self.c.a_nodes
        last = an.size - 2
        parts = [np.arange(an[k], an[k + 1] + (1 if (k == last and not self.wrap) else 0))
                 for k in cells]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=int)

    def _evaluate(self, idx: np.ndarray | None, ja: np.ndarray, ll: np.ndarray) -> np.ndarray:
        """Sums over the points ``idx`` (all: None) of their values ``(|ja|, |ll|)``, inf where
        one is infeasible."""
        if self.exclude is not None:
            return self._evaluate_except(idx, ja, ll)
        job = self.p.job if idx is None else _subjob(self.p.job, idx)
        m = job.path.n
        out = np.empty((ja.size, ll.size))
        per = max(1, CHUNK_POSTURES // max(1, ll.size * m))
        for s in range(0, ja.size, per):
            v, st, comp, _ = _values(job, self.alpha[ja[s:s + per]][:, None, None],
                                     self.rail[ll][None, :], self.so)
            out[s:s + per] = np.where(st != 0, np.inf, v).sum(axis=2)
            self._check(comp, st == 0, ja[s:s + per], ll, idx)
            if idx is None:
                self.stats.add(st)
        self.info.evaluations += ja.size * ll.size * m
        return out

    def _evaluate_except(self, idx: np.ndarray | None, ja: np.ndarray, ll: np.ndarray
                         ) -> np.ndarray:
        """:meth:`_evaluate` at the nodes ``exclude`` lets through; inf at the others."""
        assert self.exclude is not None
        job = self.p.job if idx is None else _subjob(self.p.job, idx)
        m = job.path.n
        ka, kl = np.nonzero(~self.exclude(idx, ja, ll))
        out = np.full((ja.size, ll.size), np.inf)
        comp = np.zeros((ja.size, ll.size, m, self.c.comp.shape[-1]))
        ok = np.zeros((ja.size, ll.size, m), dtype=bool)
        per = max(1, CHUNK_POSTURES // max(1, m))
        for s in range(0, ka.size, per):
            a, l = ka[s:s + per], kl[s:s + per]
            v, st, cp, _ = _values(job, self.alpha[ja[a]][:, None], self.rail[ll[l]], self.so)
            out[a, l] = np.where(st != 0, np.inf, v).sum(axis=1)
            comp[a, l], ok[a, l] = cp, st == 0
            if idx is None:
                self.stats.add(st[None])
        self._check(comp, ok, ja, ll, idx)
        self.info.evaluations += ka.size * m
        return out

    def _excluded(self, sub: np.ndarray | None, ja: np.ndarray, ll: np.ndarray,
                  sums: np.ndarray) -> np.ndarray:
        """``sums (|ja|, |ll|)`` with inf where ``exclude`` knows the nodes infeasible."""
        if self.exclude is None:
            return sums
        return np.where(self.exclude(sub, ja, ll), np.inf, sums)

    def _check(self, comp: np.ndarray, ok: np.ndarray, ja: np.ndarray, ll: np.ndarray,
               idx: np.ndarray | None) -> None:
        """The a-posteriori check: second differences of the components ``comp (|ja|, |ll|, m,
        C)`` between neighbouring final-grid nodes of a refined cell (where all three are
        feasible, ``ok``) against the assumed bounds; where one is larger, the bound becomes
        ``SAFETY`` times it."""
        pts = np.arange(self.n) if idx is None else idx
        if ja.size > 2:
            sel = np.flatnonzero((np.diff(ja)[:-1] == 1) & (np.diff(ja)[1:] == 1))
            if sel.size:
                d2 = np.abs(comp[sel + 2] - 2 * comp[sel + 1] + comp[sel]) / self.da ** 2
                self._raise(self.M_a, pts, d2, ok[sel + 2] & ok[sel + 1] & ok[sel])
        if ll.size > 2:
            d2 = np.abs(comp[:, 2:] - 2 * comp[:, 1:-1] + comp[:, :-2]) / self.dl ** 2
            self._raise(self.M_l, pts, d2, ok[:, 2:] & ok[:, 1:-1] & ok[:, :-2])

    def _raise(self, M: np.ndarray, pts: np.ndarray, d2: np.ndarray, valid: np.ndarray) -> None:
        if d2.size == 0:
            return
        seen = np.where(valid[..., None], d2, -1.0).reshape(-1, pts.size, M.shape[1]).max(axis=0)
        over = seen > M[pts]
        if np.any(over):
            rows, cols = np.nonzero(over)
            M[pts[rows], cols] = SAFETY * seen[rows, cols]
            self.info.bound_raised += 1
            self._col = None  # the column summaries are recomputed with the raised bounds
            self.sub_lb[:] = -np.inf  # and the sub-cells of the cells split before are filled

    def _refine(self, kl: int, need: np.ndarray, best_sum: float = np.inf) -> None:
        """Evaluate at final resolution the needed cells ``need (nAb, units)`` of column ``kl``
        and reduce them. The per-group structures first evaluate the middle nodes of each cell
        not seen before (its 3 x 3 node grid gives the bounds of its 4 sub-cells), then the
        other nodes of the sub-cells whose bound is at most ``best_sum`` (sum units; all of
        them by default). Every value goes to the reducer's tables through :meth:`_put`."""
        if self.p.grouping == "point":
            # a column refined for a value is exact up to it: again only for a larger one
            # (run(below_mm=...) after a search for the optimum)
            if need.any() and best_sum > self._point_done[kl]:
                self.done[:, kl] = True
                self._point_done[kl] = best_sum
                self._refine_points(kl, self._fine(kl), best_sum)
            return
        if self.p.grouping == "edge" and np.isfinite(best_sum) and not self._enumerate:
            self._refine_groups(kl, need, best_sum)
            return
        offset = self._offsets(kl)
        for u in range(need.shape[1]):
            cells = np.flatnonzero(need[:, u])
            if cells.size == 0:
                continue
            fresh = cells[~self.done[cells, kl, u]]
            if fresh.size:
                self._split_cells(kl, fresh, u)
            todo = _ok(self.sub_lb[cells, kl, :, u] + offset[u], best_sum) & ~self.sub_done[cells, kl, :, u]
            if todo.any():
                self._fill(kl, cells, todo, u)
                self.sub_done[cells, kl, :, u] |= todo

    def _refine_groups(self, kl: int, need: np.ndarray, best_sum: float) -> None:
        """One alpha per group, column ``kl``: rounds of splits and fills until no cell or
        sub-cell of a group can hold a part of a better answer. A pending one of group ``u``
        (bound ``b``, covering rail values ``r``) can only if, at some ``r``, ``b`` is below
        the group's best value in the table there (else the group's minimum there is known to
        lie elsewhere) and ``b`` plus the lower bounds of the other groups' minima there is
        below ``best_sum``. Those bounds tighten as the table fills: each round takes what the
        last one found."""
        rails = self._fine(kl)
        _, L = self._grid3(kl, np.zeros(1, dtype=int))
        upper = (rails >= L[1]).astype(int)  # the rail half (sub-cell index sl) of each rail value
        assert self._col is not None
        G = self._col[kl]  # (nAb, groups) the cells' bounds
        nAb, m = G.shape
        tol = 1e-12
        self._seed_groups(kl, rails)
        while True:
            E = self.reducer.per_group[:, :, rails].min(axis=1)  # (groups, cL) best in the table
            split = self.done[:, kl]  # (nAb, groups)
            sub = np.where(~self.sub_done[:, kl] & split[:, None, :], self.sub_lb[:, kl], np.inf)
            half = sub.reshape(nAb, 2, 2, m).min(axis=(0, 1))  # (sl, groups) pending sub-cells
            LB = np.minimum(E, np.minimum(np.where(split, np.inf, G).min(axis=0)[:, None],
                                          half.T[:, upper]))  # (groups, cL) each group's minimum
            other = np.stack([_lsum(np.delete(LB, u, axis=0), axis=0) for u in range(m)])
            with np.errstate(invalid="ignore"):
                cells = need & ~split & np.any((G[:, :, None] <= E[None] * (1 + tol) + tol)
                                               & _ok(G[:, :, None] + other[None], best_sum), axis=2)
                fill = np.zeros(sub.shape, dtype=bool)  # (nAb, 4, groups)
                for sl in (0, 1):
                    r = upper == sl
                    b = sub[:, sl::2, :, None]  # (nAb, 2, groups, 1): sub-cells 2 sa + sl
                    fill[:, sl::2] = np.any((b <= E[None, None][..., r] * (1 + tol) + tol)
                                            & _ok(b + other[None, None][..., r], best_sum), axis=3)
            if not (cells.any() or fill.any()):
                return
            for u in range(m):
                fresh = np.flatnonzero(cells[:, u])
                if fresh.size:
                    self._split_cells(kl, fresh, u)
                rows = np.flatnonzero(fill[:, :, u].any(axis=1))
                if rows.size:
                    self._fill(kl, rows, fill[rows, :, u], u)
                    self.sub_done[rows, kl, :, u] |= fill[rows, :, u]

    def _seed_groups(self, kl: int, rails: np.ndarray) -> None:
        """Each group at its best coarse alpha of column ``kl`` (the best sum of its values at
        the column's two coarse rail values) at every rail value of the column: a value of the
        group in the table at every rail value before any cell is refined."""
        S = self.c.nodes.sums[:, :, kl] + self.c.nodes.sums[:, :, kl + 1]  # (groups, nAe)
        a_eval = self.c.a_nodes[:-1] if self.wrap else self.c.a_nodes
        for u in range(S.shape[0]):
            k = int(np.argmin(S[u]))
            if np.isfinite(S[u, k]):
                ja = a_eval[[k]]
                self._put(u, ja, rails, self._rows(self.members[u], ja, rails)[0])

    def _split_cells(self, kl: int, fresh: np.ndarray, u: int) -> None:
        """Split the cells ``fresh`` of column ``kl`` for unit ``u``, in batches (memory)."""
        self.done[fresh, kl, u] = True
        self.info.refined_cells += int(fresh.size)
        per = max(1, CHUNK_POSTURES // (9 * self._points(u).size))
        for s in range(0, fresh.size, per):
            self._split(kl, fresh[s:s + per], u)

    def _points(self, u: int) -> np.ndarray:
        return np.arange(self.n) if self.p.grouping == "shared" else self.members[u]

    def _offsets(self, kl: int) -> np.ndarray:
        """What the other units add at least to a unit's bound in column ``kl``: ``(units,)``."""
        if self.p.grouping == "shared":
            return np.zeros(1)
        if self._col is None:
            self._columns()
        assert self._col is not None
        G = self._col[kl].min(axis=0)  # (groups,) each group's smallest cell bound
        if np.isposinf(G).any():
            return np.full(G.size, np.inf)
        with np.errstate(invalid="ignore"):
            return np.array([np.sum(np.delete(G, k)) for k in range(G.size)])

    def _grid3(self, kl: int, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fine alpha ``(k, 3)`` (a0, middle, a1; a1 may be nA on a full circle) and rail
        ``(3,)`` indices of the 3 x 3 node grids of the cells ``cells`` of column ``kl``."""
        an, ln = self.c.a_nodes, self.c.l_nodes
        a0, a1 = an[cells], an[cells + 1]
        l0, l1 = int(ln[kl]), int(ln[kl + 1])
        return (np.stack([a0, a0 + (a1 - a0 + 1) // 2, a1], axis=1),
                np.array([l0, l0 + (l1 - l0 + 1) // 2, l1]))

    def _split(self, kl: int, cells: np.ndarray, u: int) -> None:
        """The 3 x 3 node grid of each cell: its 4 corners from the coarse stage, its 5 middle
        nodes evaluated (to the table), the a-posteriori check on it, its sub-cells' bounds."""
        c = self.c
        pts = self._points(u)
        sub = None if self.p.grouping == "shared" else pts
        A, L = self._grid3(kl, cells)  # (k, 3), (3,)
        shape = (cells.size, 3, 3, pts.size)
        comp = np.empty(shape + (c.comp.shape[-1],))
        reg = np.empty(shape, dtype=bool)
        ok = np.empty(shape, dtype=bool)
        # the middle alpha at every rail of the grid, the cells' ends at the middle rail
        for ias, ils in (([1], [0, 1, 2]), ([0, 2], [1])):
            ja = np.unique(A[:, ias] % self.nA)
            v, st, cp, q5 = self._rows(sub, ja, L[ils])
            self._put(u, ja, L[ils], v)
            for ia in ias:
                pos = np.searchsorted(ja, A[:, ia] % self.nA)
                comp[:, ia, ils] = cp[pos]
                reg[:, ia, ils] = ((st[pos] & _IRREGULAR) == 0) & (q5[pos] >= REGULAR_Q5_RAD)
                ok[:, ia, ils] = st[pos] == 0
        node = c.corner
        for ia, dk in ((0, 0), (2, 1)):  # the corners: coarse nodes
            for il, dl in ((0, 0), (2, 1)):
                comp[:, ia, il] = c.comp[node[cells + dk], kl + dl][:, pts]
                reg[:, ia, il] = c.regular[node[cells + dk], kl + dl][:, pts]
                ok[:, ia, il] = c.feasible[node[cells + dk], kl + dl][:, pts]
        self._put_corners(kl, cells, u)
        self._check3(comp, ok, A, L, pts)
        self.sub_lb[cells, kl, :, u] = self._sub_bounds(comp, reg, A, L, kl, cells, pts)

    def _rows(self, sub: np.ndarray | None, ja: np.ndarray, ll: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The points ``sub`` (all: None) at ``alpha[ja] x rail[ll]``: the sums of their values
        ``(|ja|, |ll|)`` (inf where one is infeasible), their status ``(|ja|, |ll|, m)``,
        components ``(..., m, C)`` and |q5|."""
        job = self.p.job if sub is None else _subjob(self.p.job, sub)
        v, st, cp, q = _values(job, self.alpha[ja][:, None, None], self.rail[ll][None, :], self.so,
                               joints=True)
        assert q is not None
        q5 = np.abs(q[..., 4])
        if sub is None:
            self.stats.add(st)
        self.info.evaluations += st.size
        return self._excluded(sub, ja, ll, np.where(st != 0, np.inf, v).sum(axis=2)), st, cp, q5

    def _put(self, u: int, ja: np.ndarray, ll: np.ndarray, sums: np.ndarray) -> None:
        """Values of the table: sums ``(|ja|, |ll|)`` over unit ``u``'s points at final-grid
        nodes ``alpha[ja] x rail[ll]``. (Every value enters the reducer here.)"""
        if self.p.grouping == "shared":
            self.reducer.tot[np.ix_(ja, ll)] = sums / self.n
        else:
            self.reducer.per_group[u][np.ix_(ja, ll)] = sums

    def _put_corners(self, kl: int, cells: np.ndarray, u: int) -> None:
        """The coarse nodes that the cells own (their values from the coarse stage)."""
        c = self.c
        nAb, nLb = c.a_nodes.size - 1, c.l_nodes.size - 1
        ka = [cells] + ([cells[cells == nAb - 1] + 1] if not self.wrap else [])
        kr = [kl] + ([kl + 1] if kl == nLb - 1 else [])
        sub = None if self.p.grouping == "shared" else self._points(u)
        for k in ka:
            for r in kr:
                if k.size:
                    ja, ll = c.a_nodes[k] % self.nA, c.l_nodes[[r]]
                    sums = c.nodes.sums[u, c.corner[k], r][:, None]
                    self._put(u, ja, ll, self._excluded(sub, ja, ll, sums))

    def _check3(self, comp: np.ndarray, ok: np.ndarray, A: np.ndarray, L: np.ndarray,
                pts: np.ndarray) -> None:
        """The a-posteriori check on the 3 x 3 node grids (second differences over unequal
        steps, where the three nodes are feasible)."""
        h = np.diff(A, axis=1) * self.da  # (k, 2)
        d2 = 2.0 * ((comp[:, 2] - comp[:, 1]) / np.maximum(h[:, 1], 1e-300)[:, None, None, None]
                    - (comp[:, 1] - comp[:, 0]) / np.maximum(h[:, 0], 1e-300)[:, None, None, None])
        d2 = np.abs(d2) / np.maximum(h.sum(axis=1), 1e-300)[:, None, None, None]
        valid = ok[:, 0] & ok[:, 1] & ok[:, 2] & (h.min(axis=1) > 0)[:, None, None]
        self._raise(self.M_a, pts, d2, valid)
        g = np.diff(self.rail[L])
        if g.min() > 0:
            d2 = 2.0 * ((comp[:, :, 2] - comp[:, :, 1]) / g[1] - (comp[:, :, 1] - comp[:, :, 0]) / g[0])
            d2 = np.abs(d2) / g.sum()
            self._raise(self.M_l, pts, d2, ok[:, :, 0] & ok[:, :, 1] & ok[:, :, 2])

    def _sub_bounds(self, comp: np.ndarray, reg: np.ndarray, A: np.ndarray, L: np.ndarray,
                    kl: int, cells: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """The unit sums of the sub-cells' bounds ``(k, 4)`` (sub-cell 2 sa + sl: alpha half
        sa, rail half sl) from the 3 x 3 node grids, as :meth:`_cell_bounds` bounds a cell."""
        out, edge = self._sub_reach(A, L, pts)  # (k, 4, m)
        coarse_out = self.c.infeasible[cells, kl][:, pts]
        lbs = np.empty((cells.size, 4))
        for sa in (0, 1):
            for sl in (0, 1):
                s = 2 * sa + sl
                corners = np.stack([comp[:, sa, sl], comp[:, sa + 1, sl], comp[:, sa, sl + 1],
                                    comp[:, sa + 1, sl + 1]])  # (4, k, m, C)
                wa = (A[:, sa + 1] - A[:, sa]) * self.da  # (k,)
                wl = self.rail[L[sl + 1]] - self.rail[L[sl]]
                eps = (self.M_a[pts][None] * (wa ** 2)[:, None, None] + self.M_l[pts][None] * wl ** 2) / 8.0
                eps = eps + 1e-6 * (1.0 + np.abs(corners).max(axis=0))
                lb = _bound(corners, eps, self.kind)  # (k, m)
                r4 = reg[:, sa, sl] & reg[:, sa + 1, sl] & reg[:, sa, sl + 1] & reg[:, sa + 1, sl + 1]
                lb = np.where(r4 & ~edge[:, s], np.maximum(lb, self.floor), self.floor)
                lbs[:, s] = _lsum(np.where(out[:, s] | coarse_out, np.inf, lb), axis=1)
        return lbs

    def _sub_reach(self, A: np.ndarray, L: np.ndarray, pts: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Out of reach / near the edge per sub-cell ``(k, 4, m)`` (as :func:`_reach_cells`)."""
        job = self.p.job
        g = opw_geometry(job.robot)
        outer, inner = g.c2 + g.r, abs(g.c2 - g.r)
        wa = np.diff(A, axis=1) * self.da  # (k, 2)
        wl = np.diff(self.rail[L])  # (2,)

        def cells(T_work_cl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            d, rho_u = _reach_distance(job, T_work_cl, self.alpha[A.ravel() % self.nA], self.rail[L])
            d = d.reshape(A.shape[0], 3, 3, -1)  # (k, alpha node, rail node, m)
            out = np.empty((A.shape[0], 4, d.shape[-1]), dtype=bool)
            edge = np.empty_like(out)
            for sa in (0, 1):
                for sl in (0, 1):
                    c4 = d[:, sa:sa + 2, sl:sl + 2].reshape(A.shape[0], 4, -1)
                    lo, hi = c4.min(axis=1), c4.max(axis=1)
                    m = ((rho_u * wa[:, sa] + wl[sl]) / 2.0 + _REACH_MARGIN_MM)[:, None]
                    out[:, 2 * sa + sl] = (lo - m > outer) | (hi + m < inner)
                    edge[:, 2 * sa + sl] = hi + m > outer - EDGE_MM
            return out, edge

        out, edge = cells(job.path.T_work_cl[pts])
        if job.a_q_reference == "touch_off":  # the touch-off posture: the tool on the work frame
            o, e = cells(np.eye(4)[None])
            out, edge = out | o, edge | e
        return out, edge

    def _fill(self, kl: int, cells: np.ndarray, todo: np.ndarray, u: int) -> None:
        """Evaluate the nodes of the sub-cells ``todo (k, 4)`` of ``cells`` not yet in the table
        (all but the 3 x 3 grid), rail half by rail half, and put them in the table."""
        A, L = self._grid3(kl, cells)
        rails = self._fine(kl)
        grid_rails = np.isin(rails, L)
        sub = None if self.p.grouping == "shared" else self._points(u)
        for sl in (0, 1):
            half = (rails < L[1]) == (sl == 0)
            every, off_grid = [], []
            for k, ka in enumerate(cells):
                owned = self._alphas(np.array([ka]))
                for sa in (0, 1):
                    if todo[k, 2 * sa + sl]:
                        al = owned[(owned < A[k, 1]) == (sa == 0)]
                        every.append(al)
                        off_grid.append(al[~np.isin(al, A[k])])
            if not every:
                continue
            for ja, ll in ((np.unique(np.concatenate(every)), rails[half & ~grid_rails]),
                           (np.unique(np.concatenate(off_grid)), rails[half & grid_rails])):
                if ja.size and ll.size:
                    self._put(u, ja, ll, self._evaluate(sub, ja, ll))

    def _refine_points(self, kl: int, ll: np.ndarray, best: float) -> None:
        """Per-point structures, one rail column. Each point is first evaluated at a seed alpha
        (its best coarse node of the column; free: then its best alpha at the rail value
        before), which bounds its minimum from above. Its live alpha cells are those whose
        2-D bound (from the coarse stage) is below that (free), or whose best path through
        them can beat the incumbent (with the step bound). Their coarse nodes are evaluated at
        each rail value, which bounds them along alpha only; the cells whose bound is still
        below the point's best value (free), or whose best path can still beat the incumbent
        (step bound), are refined. Each rail value's table ``(nA, n)``, inf where not
        evaluated, goes to the reducer. ``best`` (sum units) plays the incumbent: a rail value
        whose value is at most it comes out exact; any other's is an upper bound (its table
        holds feasible values) that may lie above the value."""
        c, n = self.c, self.n
        wa = np.diff(c.a_nodes) * self.da
        _, edge = _reach_cells(self.p, self.alpha[c.a_nodes % self.nA], self.rail[ll], wa,
                               np.zeros(ll.size), lambda d: np.stack([d[:-1], d[1:]]))  # (nAb, cL, n)
        lb2 = np.concatenate([self._cell_bounds(slice(s, s + BLOCK_POINTS), slice(kl, kl + 1))[0]
                              for s in range(0, n, BLOCK_POINTS)], axis=1)  # (nAb, n)
        seed = self._seed(kl)
        refined = np.zeros(lb2.shape, dtype=bool)  # (cell, point) refined at some rail value
        tol = 1e-12
        if self.w is None:
            for r in range(ll.size):
                E = np.full((self.nA, n), np.inf)
                E[seed, np.arange(n)] = v = self._triples(np.arange(n), seed, ll[r], stats=True)[0]
                live = (lb2 <= v[None] * (1 + tol) + tol) & np.isfinite(lb2)
                lb = self._rail_bounds(kl, ll[r], live, lb2, edge[:, r], E)
                refined |= self._refine_free(ll[r], lb, live, E, best)
                best_alpha = np.argmin(E, axis=0)
                seed = np.where(np.isfinite(E[best_alpha, np.arange(n)]), best_alpha, seed)
        else:  # the DP's bounds over every rail value of the column at once
            live = self._path_cells(lb2[:, None], best)[:, 0]
            tables, bounds = [], []
            for r in range(ll.size):
                E = np.full((self.nA, n), np.inf)
                E[seed, np.arange(n)] = self._triples(np.arange(n), seed, ll[r], stats=True)[0]
                bounds.append(self._rail_bounds(kl, ll[r], live, lb2, edge[:, r], E))
                tables.append(E)
            need = self._path_cells(np.stack(bounds, axis=1), best) & live[:, None]
            for r, E in enumerate(tables):
                refined |= need[:, r]
                self._refine_cells(ll[r], need[:, r], E)
                tables[r] = None  # type: ignore[call-overload]
        self.info.refined_cells += int(refined.sum())

    def _rail_bounds(self, kl: int, l: int, live: np.ndarray, lb2: np.ndarray, edge: np.ndarray,
                     E: np.ndarray) -> np.ndarray:
        """The live cells' coarse nodes evaluated at rail index ``l`` (values to ``E (nA, n)``):
        their bounds along alpha there; the 2-D bound ``lb2`` elsewhere. ``(nAb, n)``."""
        c, n = self.c, self.n
        nAb = c.a_nodes.size - 1
        at = np.zeros((nAb + 1, n), dtype=bool)
        at[:-1] |= live
        at[1:] |= live
        if self.wrap:  # the closing node is node 0
            at[0] |= at[-1]
        pos, pts = np.nonzero(at[:-1] if self.wrap else at)
        node_of = c.a_nodes % self.nA  # fine alpha of each node position
        v, st, cp, q5 = self._triples(pts, node_of[pos], l, joints=True)
        E[node_of[pos], pts] = v
        comp = np.zeros((nAb + 1, n, c.comp.shape[-1]))
        reg = np.zeros((nAb + 1, n), dtype=bool)
        comp[pos, pts] = cp
        reg[pos, pts] = ((st & _IRREGULAR) == 0) & (q5 >= REGULAR_Q5_RAD)
        if self.wrap:
            comp[-1], reg[-1] = comp[0], reg[0]
        wa = np.diff(c.a_nodes) * self.da
        eps = (self.M_a[None] * (wa ** 2)[:, None, None]) / 8.0
        eps = eps + 1e-9 * (1.0 + np.maximum(np.abs(comp[:-1]), np.abs(comp[1:])).max(axis=-1,
                                                                                       keepdims=True))
        lb = _bound(np.stack([comp[:-1], comp[1:]]), eps, self.kind)
        lb = np.where(reg[:-1] & reg[1:] & ~edge, np.maximum(lb, self.floor), self.floor)
        return np.where(live, np.where(c.infeasible[:, kl], np.inf, lb), lb2)

    def _refine_cells(self, l: int, need: np.ndarray, E: np.ndarray, *, reduce: bool = True) -> None:
        """The fine alphas of the cells ``need (nAb, n)`` at rail index ``l`` into ``E``; then
        (``reduce``) ``E`` to the reducer."""
        ja_of, count = self._fine_alphas(self.c.a_nodes[:-1] if self.wrap else self.c.a_nodes)
        ks, idx = np.nonzero(need)
        ja = ja_of[ks][np.arange(ja_of.shape[1])[None, :] < count[ks, None]]  # cell by cell
        idx = np.repeat(idx, count[ks])
        if ja.size:
            E[ja, idx] = self._triples(idx, ja, l)[0]
        if reduce:
            self.reducer.add(int(l), E[:, None, :])

    def _refine_free(self, l: int, lb: np.ndarray, live: np.ndarray, E: np.ndarray, best: float
                     ) -> np.ndarray:
        """Per point without the step bound, rail index ``l``: refine in rounds, each point's
        open cells of smallest bound first (1, 2, 4, ... a round), until the rail value cannot
        beat ``best`` (sum units) or no cell is left that can hold a part of a better value;
        then ``E (nA, n)`` to the reducer. Returns the cells refined ``(nAb, n)``.

        A point's minimum is at least ``low``: its best value found, or the smallest bound of
        its open cells (live, not refined, bound at most that value). The rail value is at
        least the sum ``P`` of ``low``; a cell can hold a part of a value below ``best`` only
        if its bound exceeds its point's ``low`` by at most ``best - P``. So at the end every
        point's minimum is in ``E`` wherever the rail value can beat ``best``."""
        done = np.zeros(lb.shape, dtype=bool)
        tol, k = 1e-12, 1
        while True:
            ub = E.min(axis=0)  # (n,) the best value found per point
            with np.errstate(invalid="ignore"):
                open_ = live & ~done & np.isfinite(lb) & (lb <= ub[None] * (1 + tol) + tol)
            low = np.minimum(ub, np.where(open_, lb, np.inf).min(axis=0))
            P = float(_lsum(low[None], axis=1)[0])
            if not P <= best:
                break
            with np.errstate(invalid="ignore"):
                cand = open_ & (lb - low[None] <= best - P)
            if not cand.any():
                break
            order = np.argsort(np.where(cand, lb, np.inf), axis=0, kind="stable")[:k]  # (k', n)
            need = np.zeros(lb.shape, dtype=bool)
            np.put_along_axis(need, order, True, axis=0)
            need &= cand
            self._refine_cells(l, need, E, reduce=False)
            done |= need
            k *= 2
        self.reducer.add(int(l), E[:, None, :])
        return done

    def _seed(self, kl: int) -> np.ndarray:
        """Each point's best coarse node of column ``kl`` (its fine alpha index ``(n,)``), from the
        coarse components and feasibility at the column's two rail values."""
        c = self.c
        comp = c.comp[:, kl:kl + 2].astype(np.float64)  # (nAe, 2, n, C)
        v = (comp[..., 0] if self.kind == "signed" else np.abs(comp).sum(axis=-1)
             if self.kind == "abs" else np.linalg.norm(comp, axis=-1))
        v = np.where(c.feasible[:, kl:kl + 2], v, np.inf).min(axis=1)  # (nAe, n)
        a_eval = c.a_nodes[:-1] if self.wrap else c.a_nodes
        return a_eval[np.argmin(v, axis=0)]

    def _triples(self, idx: np.ndarray, ja: np.ndarray, l: int, *, joints: bool = False,
                 stats: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The points ``idx`` at ``alpha[ja]`` (one each) and rail index ``l``: one candidate on
        the path of those points. Values ``(m,)`` (inf where infeasible), status, components
        ``(m, C)`` and |q5| (with ``joints``; else empty)."""
        m = idx.size
        out = np.empty(m)
        st = np.empty(m, dtype=np.uint8)
        comp = np.empty((m, self.c.comp.shape[-1]) if joints else (0, 0))
        q5 = np.empty(m if joints else 0)
        # alphas that most points need: whole rows (cheaper per posture than single postures)
        alphas, counts = np.unique(ja, return_counts=True)
        rows = alphas[counts >= ROW_SHARE * self.n]
        single = ~np.isin(ja, rows)
        if rows.size:
            self._rows_to_triples(idx, ja, l, rows, joints, out, st, comp, q5)
            self.info.evaluations += rows.size * self.n - int((~single).sum())
        # by alpha: the kernel then solves the touch-off posture once per alpha, not per point
        order = np.lexsort((idx, ja))
        order = order[single[order]]
        for s in range(0, order.size, TRIPLE_CHUNK):
            sl = order[s:s + TRIPLE_CHUNK]
            v, st[sl], cp, q = _values(_subjob(self.p.job, idx[sl]), self.alpha[ja[sl]], self.rail[l],
                                       self.so, joints=joints)
            out[sl] = np.where(st[sl] != 0, np.inf, v)
            if joints:
                assert q is not None
                comp[sl], q5[sl] = cp, np.abs(q[..., 4])
        if stats and m == self.n:
            self.stats.add(st[None, None])
        self.info.evaluations += m
        return out, st, comp, q5

    def _rows_to_triples(self, idx: np.ndarray, ja: np.ndarray, l: int, rows: np.ndarray,
                         joints: bool, out: np.ndarray, st: np.ndarray, comp: np.ndarray,
                         q5: np.ndarray) -> None:
        """The triples whose alpha is in ``rows`` from whole rows (every point at those alphas)."""
        per = max(1, CHUNK_POSTURES // self.n)
        for s in range(0, rows.size, per):
            chunk = rows[s:s + per]
            v, sr, cp, q = _values(self.p.job, self.alpha[chunk][:, None], self.rail[l], self.so,
                                   joints=joints)  # (k, n)
            sel = np.flatnonzero(np.isin(ja, chunk))
            k = np.searchsorted(chunk, ja[sel])
            st[sel] = sr[k, idx[sel]]
            out[sel] = np.where(st[sel] != 0, np.inf, v[k, idx[sel]])
            if joints:
                assert q is not None
                comp[sel], q5[sel] = cp[k, idx[sel]], np.abs(q[k, idx[sel], 4])

    def _fine_alphas(self, a_eval: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The fine alphas of each alpha cell without its coarse node, as rows of a padded
        table ``(nAb, width)``: row k holds cell k's first ``count[k]`` alphas."""
        nodes = np.zeros(self.nA, dtype=bool)
        nodes[a_eval] = True
        fine = [j[~nodes[j]] for j in (self._alphas(np.array([k])) for k in range(self.c.a_nodes.size - 1))]
        count = np.array([f.size for f in fine])
        table = np.zeros((count.size, max(1, count.max())), dtype=int)
        for k, f in enumerate(fine):
            table[k, :f.size] = f
        return table, count

    def _path_cells(self, lb: np.ndarray, best: float) -> np.ndarray:
        """With the step bound: the cells ``(nAb, cL, n)`` whose best path through them (a DP
        over the points of the bounds ``lb``) is below ``best``."""
        fw, bw = self._dp_bounds(lb)  # every rail value of the column at once
        finite = np.isfinite(lb)
        through = np.where(finite, fw + bw - np.where(finite, lb, 0.0), np.inf)
        return _ok(through, best)

    def _best_sum(self) -> float:
        """The best feasible value so far (sum units), with the outside incumbent."""
        r, g = self.reducer, self.p.grouping
        if g == "shared":
            f = float(r.tot.min())
        elif g == "edge":
            f = float(r.per_group.min(axis=1).sum(axis=0).min() / self.n)
        else:
            f = float(r.best.min())
        f = min(f, self.incumbent)
        return f * self.n * (1.0 + 1e-12) + 1e-9 if np.isfinite(f) else np.inf

    # -- the search -----------------------------------------------------------------------
    def run(self, progress: Callable[[float], None] | None = None, *, below_mm: float | None = None
            ) -> None:
        """Refine, best first, every cell that can beat the best value found (or, with
        ``below_mm``, every cell whose bound is at most that mean value)."""
        nLb = self.c.l_nodes.size - 1
        self.info.coarse_cells = int(self.done.size)
        fixed = None if below_mm is None else below_mm * self.n * (1.0 + 1e-12) + 1e-9
        self._enumerate = below_mm is not None
        for _ in range(8):  # re-examination rounds after a raised bound
            raised = self.info.bound_raised
            best = fixed if fixed is not None else self._best_sum()
            if fixed is None and not np.isfinite(best):  # below_mm=inf: every cell
                best = self._coarse_incumbent()
            bounds = np.array([self._needed(kl, best)[0] for kl in range(nLb)])
            for kl in np.argsort(bounds, kind="stable"):
                if fixed is None:
                    best = min(best, self._best_sum())
                lb, need = self._needed(int(kl), best)
                if lb > best or np.isposinf(lb):
                    break  # the columns left are sorted by their bound: none can beat best
                self._refine(int(kl), need, best)
                if progress:
                    progress(float(self.done.any(axis=(0, 2)).mean()))
            if self.info.bound_raised == raised:
                return
        # the bounds kept rising: certify nothing, evaluate every cell left
        for kl in range(nLb):
            self._refine(kl, np.ones(self.done.shape[::2], dtype=bool))

    def _coarse_incumbent(self) -> float:
        """A feasible value from the coarse nodes (sum units): they are final-grid nodes."""
        return self.c.nodes.best()


def certified_grid(problem: PostureProblem, alpha: np.ndarray, rail_mm: np.ndarray, *,
                   stiffness_only: bool = False, strides: tuple[int, int] = COARSE_STRIDES,
                   incumbent_mm: float = np.inf,
                   progress: Callable[[float], None] | None = None,
                   exclude: Exclude | None = None,
                   ) -> tuple[float, np.ndarray, int, _Reducer, _Stats, _Search]:
    """The exhaustive grid optimum of :func:`~millpose.optimize.exact.solve_grid`, certified
    from a coarse grid (see the module docstring for what is guaranteed).

    ``incumbent_mm``: a feasible objective known from elsewhere (another configuration);
    cells that cannot beat it are not refined, and the result is then inf when nothing here
    beats it. Returns (objective, alpha per group, rail index, the reducer (its tables hold
    the refined cells, inf elsewhere), the feasibility stats, the search (``.info`` says what
    it did; ``.run(below_mm=F)`` refines every cell that may hold a value <= F)).

    ``exclude(points, ja, ll) -> (|ja|, |ll|) bool``: fine nodes (alpha indices ``ja`` x rail
    indices ``ll``) where the points ``points`` (None: all) are known infeasible by a check the
    problem's job leaves out (a lazy collision check): the shared and per-edge refinements put
    inf in the table there, and do not compute the values of the nodes they fill (the middle
    nodes of a split cell are evaluated all the same: their components bound the sub-cells).
    """
    stats = _Stats(problem.job.path.n)
    cells = coarse_strides(alpha.size, rail_mm.size, strides)
    # another configuration's incumbent: no need to say why in detail when nothing is in reach
    coarse = _coarse(problem, alpha, rail_mm, stiffness_only, cells, stats,
                     reachable=bool(np.isfinite(incumbent_mm)))
    search = _Search(problem, alpha, rail_mm, stiffness_only, coarse, stats, incumbent_mm, exclude)
    search.run(progress)
    obj, alpha_g, l = search.reducer.result()
    return obj, alpha_g, l, search.reducer, stats, search

