"""Top-level optimization: one call per decision structure and method, and the paper's table."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from millpose.errormodel import Evaluation, evaluate
from millpose.exceptions import InfeasibleError, InputError
from millpose.geometry.world import build_world
from millpose.job import Job, SearchOptions
from millpose.optimize.certified import _Search, certified_grid
from millpose.optimize.exact import (
    _finish,
    _full_circle,
    _in_range,
    _refine,
    _window,
    infeasibility_report,
    point_table,
    solve_exact,
    solve_exact_grid,
    solve_grid,
)
from millpose.optimize.ga import solve_ga
from millpose.optimize.lazy import (
    CollisionCheck,
    PointColumns,
    best_cell,
    excluder,
    settle_edges,
    settle_points,
)
from millpose.optimize.problem import GROUPINGS, PostureProblem, Solution
from millpose.pathcheck import dense_path, group_starts, path_clearance, shared_sweeps_fit, wrist_sweeps

__all__ = ["Settings", "OptimizationResult", "optimize", "paper_comparison", "PAPER"]

METHODS = ("exact", "ga", "grid")
MAX_GA_SIZE = 100_000  # population and generations: far beyond any useful run

# The seed paper's reported optima (section 4).
PAPER = {
    "stiffness_only": {"objective_mm": 0.831, "mean_abs_a_k_mm": 0.831, "alpha_deg": [352.1],
                       "rail_mm": -201.5},
    "shared": {"objective_mm": 1.211, "mean_abs_a_q_mm": 0.350, "mean_abs_a_k_mm": 0.861,
               "alpha_deg": [98.4], "rail_mm": -30.4},
    "edge": {"objective_mm": 0.958, "mean_abs_a_q_mm": 0.265, "mean_abs_a_k_mm": 0.693,
             "alpha_deg": [101.7, 11.3, 90.3, 0.4], "rail_mm": -30.5},
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Solver settings (defaults are the documented ones); validated on construction."""

    method: str = "exact"
    grouping: str = "shared"
    configuration: int | str = "job"  # "job", "auto" or 0..7
    max_alpha_step_deg: float | None = None
    alpha_step_deg: float = 1.0  # exact/grid table resolution
    rail_step_mm: float = 5.0
    refine: bool = True
    exhaustive: bool = False  # evaluate the whole table instead of the certified search
    pop_size: int = 100  # GA
    generations: int = 100
    seed: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.grouping not in GROUPINGS:
            raise InputError(f"grouping must be one of {GROUPINGS}, got {self.grouping!r}")
        if not (self.configuration in ("job", "auto") or (
                isinstance(self.configuration, int) and 0 <= self.configuration <= 7)):
            raise InputError(f"configuration must be 'job', 'auto' or 0..7, got {self.configuration!r}")
        for name in ("alpha_step_deg", "rail_step_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"--{name.replace('_', '-')} must be a positive number, got {v!r}")
        if self.alpha_step_deg > 360:
            raise InputError("--alpha-step-deg must be at most 360")
        m = self.max_alpha_step_deg
        if m is not None and not (np.isfinite(m) and m > 0):
            raise InputError(f"--max-alpha-step-deg must be a positive number, got {m!r}")
        if not (2 <= self.pop_size <= MAX_GA_SIZE and 1 <= self.generations <= MAX_GA_SIZE):
            raise InputError(f"the GA needs --pop-size in 2..{MAX_GA_SIZE} and --generations in "
                             f"1..{MAX_GA_SIZE}, got {self.pop_size} and {self.generations}")

    def to_document(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class OptimizationResult:
    """The optimum of one structure: the problem it solved (with the chosen configuration),
    the solver's solution, alpha per point and the evaluation there (with joints)."""

    problem: PostureProblem
    solution: Solution
    alpha: np.ndarray  # (n,) per point [rad]
    evaluation: Evaluation
    settings: Settings
    configurations_tried: list[int]
    wall_time_s: float
    wrist_sweeps: list[str] = dataclasses.field(default_factory=list)  # empty: the path fits
    configurations_beaten: list[int] = dataclasses.field(default_factory=list)  # pruned by a bound
    evaluations_all: int = 0  # postures evaluated over every configuration tried

    @property
    def job(self) -> Job:
        return self.problem.job

    @property
    def piece_starts(self) -> list[int]:
        return piece_starts(self.problem)

    def details(self) -> dict:
        """The solver's report: constraints, path check, ranges, settings (document units)."""
        s = self.solution
        return {
            "grid_objective_mm": None if not np.isfinite(s.grid_objective_mm) else s.grid_objective_mm,
            "constraints": {
                "reachable": True, "joint_limits": self.job.robot.limits_convention,
                "min_abs_q5_deg": float(np.rad2deg(self.job.min_abs_q5_rad)),
                "one_configuration_along_path": True,
                "rail_range_mm": list(self.problem.rail_bounds_mm),
                "max_alpha_step_deg": self.settings.max_alpha_step_deg,
                "wrist_sweep_fits_limits": not self.wrist_sweeps,
            },
            "path_check": {"wrist_sweep_fits_limits": not self.wrist_sweeps,
                           "violations": list(self.wrist_sweeps)},
            "search": self._search_details(),
            "alpha_range_deg": np.rad2deg(self.problem.alpha_range_rad).tolist(),
            "rail_range_mm": list(self.problem.rail_bounds_mm),
            "settings": self.settings.to_document(),
        }


    def _search_details(self) -> dict:
        s = self.solution
        out = {"certified": bool(s.certified),
               "evaluations": int(s.evaluations), "evaluations_all_configurations": self.evaluations_all,
               "configurations_beaten": list(self.configurations_beaten)}
        if s.evaluations_exhaustive:
            out["evaluations_exhaustive"] = int(s.evaluations_exhaustive)
            out["evaluations_saved"] = int(s.evaluations_exhaustive - s.evaluations)
        return out


MAX_GRID_CELLS = 5e7  # alpha x rail values of a table: 400 MB of sums for the shared structure


def _grids(problem: PostureProblem, settings: Settings) -> tuple[np.ndarray, np.ndarray]:
    a0, a1 = problem.alpha_range_rad
    r0, r1 = problem.rail_bounds_mm
    n_alpha = (a1 - a0) / np.deg2rad(settings.alpha_step_deg)
    n_rail = (r1 - r0) / settings.rail_step_mm + 1
    if n_alpha * n_rail > MAX_GRID_CELLS:
        raise InputError(f"the grid of {n_alpha:.3g} alphas x {n_rail:.3g} rail values exceeds "
                         f"{MAX_GRID_CELLS:.0e} cells; use a coarser --alpha-step-deg / --rail-step-mm")
    alpha = np.arange(a0, a1 - 1e-12, np.deg2rad(settings.alpha_step_deg))
    rail = np.arange(r0, r1 + 1e-9, settings.rail_step_mm)
    if rail[-1] < r1 - 1e-9:
        rail = np.append(rail, r1)
    return alpha, rail




def piece_starts(problem: PostureProblem) -> list[int]:
    """Where separately milled pieces begin: each edge of an edge-wise cut (paper 4.2)."""
    return group_starts(problem.job.path.group) if problem.grouping == "edge" else []


def _sweeps(problem: PostureProblem, x: np.ndarray) -> list[str]:
    alpha = problem.point_alpha(x[None])[0]
    ev = evaluate(problem.job, alpha, x[-1])
    assert ev.q is not None
    starts = piece_starts(problem)
    out = wrist_sweeps(problem.job, alpha, x[-1], ev.q, starts)
    worst = path_clearance(problem.job, alpha, x[-1], ev.q, starts)["path"]
    if worst is not None and worst["collides"]:  # the points are free: the moves between them are not
        i = worst["move"]
        out.append(f"p{i + 1} -> p{i + 2}: {' and '.join(worst['closest_pair'])} come "
                   f"{worst['min_clearance_mm']:.1f} mm close on the straight move (clearance "
                   f"{worst['clearance_mm']:g} mm)")
    return out


def _shared_with_fitting_sweep(problem: PostureProblem, tot: np.ndarray, alpha: np.ndarray,
                               rail: np.ndarray, sol: Solution, search: _Search | None = None,
                               lazy: CollisionCheck | None = None) -> Solution | None:
    """The best shared-alpha cell of the table whose wrist sweep fits the limits, or None.

    Exact at table resolution: cells are checked best first (:func:`~millpose.optimize.lazy.
    best_cell`) through the evaluation kernel on the densely sampled path. ``tot (nA, nL)``
    holds the mean objective of the cells evaluated (inf elsewhere). With a certified
    ``search``, whose table holds only the cells that could beat the unconstrained optimum,
    the search then refines every cell that may hold a value below the best fitting one found,
    until no new cell comes in: the cell is then the best fitting one of the whole table. With
    ``lazy`` (the search ran without the collision check) a cell's CL points are checked first.
    """
    sweep_fits, checked = _sweep_fits(problem, alpha, rail)
    before = sol.evaluations if search is None else search.info.evaluations
    found = best_cell(tot, search, _cl_free(problem, lazy, alpha, rail), sweep_fits)
    after = sol.evaluations if search is None else search.info.evaluations
    if found is None:
        return None
    a, l = found
    f = float(tot[a, l])
    return Solution(alpha_group=np.array([alpha[a]]), rail_mm=float(rail[l]), objective_mm=f,
                    evaluations=sol.evaluations + after - before + checked[0],
                    wall_time_s=sol.wall_time_s, grid_objective_mm=f,
                    evaluations_exhaustive=sol.evaluations_exhaustive, certified=sol.certified)


def _sweep_fits(problem: PostureProblem, alpha: np.ndarray, rail: np.ndarray
                ) -> tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], list[int]]:
    """The dense-path check of shared-alpha cells (wrist sweep, collisions along the MoveL
    replay) and a counter of the postures it evaluates."""
    dense = dense_path(problem.job.path)
    checked = [0]

    def fits(a: np.ndarray, l: np.ndarray) -> np.ndarray:
        checked[0] += a.size * dense.n
        return shared_sweeps_fit(problem.job, alpha[a], rail[l], dense)

    return fits, checked


def _cl_free(problem: PostureProblem, lazy: CollisionCheck | None, alpha: np.ndarray,
             rail: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """The lazy collision check of shared-alpha cells at their CL points (None without)."""
    if lazy is None:
        return None
    points = np.arange(problem.job.path.n)
    return lambda a, l: lazy.free(points, alpha[a], rail[l])


def _lazy_check(problem: PostureProblem, settings: Settings) -> CollisionCheck | None:
    """The collision check to enforce after the search (:mod:`millpose.optimize.lazy`), or None
    when the kernel keeps it (the exhaustive table, the GA) or there is none."""
    job = problem.job
    if (not job.collision_check or settings.exhaustive or settings.method == "ga"
            or build_world(job.robot, job.tool, job.cell).n_pairs == 0):
        return None
    return CollisionCheck(job)


def _lazy_solve(problem: PostureProblem, alpha: np.ndarray, rail: np.ndarray, stiffness_only: bool,
                incumbent_mm: float, lazy: CollisionCheck) -> tuple[Solution, _Search]:
    """The certified search without the collision check in the kernel, made exact under it
    (:mod:`millpose.optimize.lazy`): the grid optimum of the table with the check."""
    t0 = time.perf_counter()
    free = dataclasses.replace(problem, job=problem.job.replace(collision_check=False))
    point = problem.grouping == "point"  # (its refinement has no use for the pre-check)
    *_, stats, search = certified_grid(free, alpha, rail, stiffness_only=stiffness_only,
                                       incumbent_mm=incumbent_mm,
                                       exclude=None if point else excluder(lazy, alpha, rail))
    dense = [0]
    if problem.grouping == "shared":  # at the CL points, then along the path (as the fallback)
        sweep_fits, dense = _sweep_fits(problem, alpha, rail)
        found = best_cell(search.reducer.tot, search, _cl_free(problem, lazy, alpha, rail),
                          sweep_fits, limit_mm=incumbent_mm)
        obj, alpha_g, l = ((np.inf, np.zeros(1), 0) if found is None else
                           (float(search.reducer.tot[found]), np.array([alpha[found[0]]]), found[1]))
    elif point:  # each rail value settled by its column, in the order of the search's values
        columns = PointColumns(lazy, free.job, alpha, stiffness_only=stiffness_only, w=search.w,
                               wrap=search.wrap)
        obj, alpha_g, l = settle_points(search, columns, limit_mm=incumbent_mm)
        dense = [columns.evaluations]
    else:
        members = [np.flatnonzero(problem.group_of_point == k) for k in range(problem.n_groups)]
        settle_edges(search, lazy, members, alpha, rail, limit_mm=incumbent_mm)
        obj, alpha_g, l = search.reducer.result()
    evals = search.info.evaluations + lazy.postures + dense[0]
    if not np.isfinite(obj) or obj > incumbent_mm:
        if np.isfinite(incumbent_mm):
            raise _Beaten(evals)
        if not np.all(stats.ever_ok):  # infeasible without the collision check too
            raise InfeasibleError(infeasibility_report(problem, stats))
        raise _all_collide(problem)
    sol = _finish(problem, obj, alpha_g, float(rail[l]), alpha, rail, evals, stats, False,
                  stiffness_only, t0)
    return dataclasses.replace(sol, certified=True), search


def _all_collide(problem: PostureProblem) -> InfeasibleError:
    """Nothing feasible once the lazy collision check has decided."""
    return InfeasibleError(
        f"configuration {problem.job.configuration}: every posture that passes the other "
        f"constraints brings two collision bodies closer than "
        f"{problem.job.collision_clearance_mm:g} mm"
        + (" (at the CL points or along the path), or its wrist sweep leaves the limits"
           if problem.grouping == "shared" else ""))


def _streams(problem: PostureProblem, settings: Settings, incumbent_mm: float) -> bool:
    """Per point with the alpha-step bound and no incumbent, the whole table is streamed
    instead of the certified search: there the search evaluates 70-75 % of the table through
    its per-point bookkeeping, measured 1.45 times slower (README, The certified search)."""
    return (problem.grouping == "point" and problem.max_alpha_step_rad is not None
            and not settings.exhaustive and settings.method != "ga" and not np.isfinite(incumbent_mm))


def _streamed_dp(problem: PostureProblem, alpha: np.ndarray, rail: np.ndarray, stiffness_only: bool,
                 lazy: CollisionCheck | None) -> Solution:
    """The grid optimum per point with the alpha-step bound from the whole table, streamed by
    :func:`~millpose.optimize.exact.solve_grid` without the collision check; with one
    (``lazy``) the rail values are then settled with it (:class:`~millpose.optimize.lazy.
    PointColumns`) in the order of their values without it (a lower bound of their values with
    it), until none left can beat the best settled one."""
    t0 = time.perf_counter()
    free = problem if lazy is None else dataclasses.replace(
        problem, job=problem.job.replace(collision_check=False))
    obj, alpha_g, l, reducer, stats = solve_grid(free, alpha, rail, stiffness_only=stiffness_only)
    evals = alpha.size * rail.size * problem.job.path.n
    if lazy is not None and np.isfinite(obj):
        columns = PointColumns(lazy, free.job, alpha, stiffness_only=stiffness_only, w=reducer.w,
                               wrap=reducer.wrap)
        obj, alpha_g, l = settle_points(None, columns, table=reducer.best, rail_mm=rail)
        evals += columns.evaluations + lazy.postures
        if not np.isfinite(obj):
            raise _all_collide(problem)
    return _finish(problem, obj, alpha_g, float(rail[l]), alpha, rail, evals, stats, False,
                   stiffness_only, t0)


def _configurations(job: Job, settings: Settings) -> list[int]:
    if settings.configuration == "auto":
        return list(range(8))
    if settings.configuration == "job":
        return [job.configuration]
    return [int(settings.configuration)]


def _ga_diagnosis(problem: PostureProblem) -> str:
    """Why nothing is feasible, from a coarse exact table (10 deg x 20 rail steps)."""
    lo, hi = problem.alpha_range_rad
    obj, _, _, _, stats = solve_grid(problem, np.arange(lo, hi, np.deg2rad(10.0)),
                                     np.linspace(*problem.rail_bounds_mm, 21))
    if np.isfinite(obj):
        return "the exact solver finds feasible postures on a coarse grid: use --method exact"
    return infeasibility_report(problem, stats)


class _Beaten(Exception):
    """A configuration's lower bound cannot beat the incumbent of another one (after
    ``evaluations`` postures)."""

    def __init__(self, evaluations: int = 0):
        super().__init__(evaluations)
        self.evaluations = int(evaluations)


def _sweep_check(problem: PostureProblem) -> Callable[[np.ndarray], np.ndarray]:
    """``accept(X (B, n_var)) -> (B,) bool``: the wrist sweep of each candidate fits its limits
    (for the refinement; a per-group or per-point check stops at the first that fits)."""
    if problem.grouping == "shared":
        dense = dense_path(problem.job.path)
        return lambda X: shared_sweeps_fit(problem.job, X[:, 0], X[:, 1], dense)

    def accept(X: np.ndarray) -> np.ndarray:
        ok = np.zeros(len(X), dtype=bool)
        for k, x in enumerate(X):
            if not _sweeps(problem, x):
                ok[k] = True
                break
        return ok

    return accept


def _refined(problem: PostureProblem, sol: Solution, alpha: np.ndarray, rail: np.ndarray,
             stiffness_only: bool, fits: bool, lazy: CollisionCheck | None = None
             ) -> tuple[Solution, list[str]]:
    """The local refinement of a grid solution (every branch ends here): never worse, still
    feasible, and, when the grid solution's wrist sweep fits, still fitting. With ``lazy`` and one
    shared alpha the local tables are computed without the collision check and a level takes its
    best candidate that the check passes (the same candidate: each is one cell); with the alpha-step
    bound the DP's columns are settled as the grid's (:class:`~millpose.optimize.lazy.PointColumns`);
    per edge and free per point, a level's candidate combines each group's best alpha, so the check
    stays in the kernel there."""
    step_a = alpha[1] - alpha[0] if alpha.size > 1 else np.deg2rad(1.0)
    step_l = rail[1] - rail[0] if rail.size > 1 else 1.0
    x0 = sol.x
    table, free = problem, None
    if lazy is not None and problem.grouping == "shared":
        table = dataclasses.replace(problem, job=problem.job.replace(collision_check=False))
        points = np.arange(problem.job.path.n)

        def free(X: np.ndarray) -> np.ndarray:
            return lazy.free(points, problem.point_alpha(X), X[:, -1])

    column, checked = None, 0 if lazy is None else lazy.postures
    if lazy is not None and problem.grouping == "point" and problem.max_alpha_step_rad is not None:
        # the DP refines the rail value over whole columns: each settled as the grid's are
        column = PointColumns(lazy, problem.job.replace(collision_check=False), alpha,
                              stiffness_only=stiffness_only,
                              w=_window(problem, alpha[1] - alpha[0] if alpha.size > 1 else 1.0),
                              wrap=_full_circle(problem, alpha)).value
    x, f, e = _refine(table, x0, sol.objective_mm, step_a, step_l, stiffness_only, alpha, free, column)
    sweeps = _sweeps(problem, x)
    if sweeps and fits:  # the free refinement left the limits: again, keeping the sweep fitting
        sweep = _sweep_check(problem)

        def accept(X: np.ndarray) -> np.ndarray:
            ok = np.ones(len(X), dtype=bool) if free is None else free(X)
            if ok.any():
                ok[ok] = sweep(X[ok])
            return ok

        x, f, e2 = _refine(table, x0, sol.objective_mm, step_a, step_l, stiffness_only, alpha, accept,
                           column)
        e += e2
        sweeps = _sweeps(problem, x)
    if column is not None and lazy is not None:
        e += lazy.postures - checked  # (the local tables of the free structures check in the kernel)
    out = dataclasses.replace(sol, alpha_group=_in_range(problem, np.asarray(x[:-1], dtype=float)),
                              rail_mm=float(x[-1]), objective_mm=float(f), evaluations=sol.evaluations + e)
    return out, sweeps


def _solve_one(problem: PostureProblem, settings: Settings, stiffness_only: bool,
               progress: Callable[[str], None] | None, incumbent_mm: float = np.inf
               ) -> tuple[Solution, list[str]]:
    """The optimum of one configuration and its wrist-sweep violations (empty: it fits).

    With ``incumbent_mm`` (a fitting optimum of another configuration) the certified search
    refines only what can beat it, and raises :class:`_Beaten` when nothing does."""
    cfg, n = problem.job.configuration, problem.job.path.n
    if settings.method == "ga":
        if progress:
            progress(f"configuration {cfg}: GA, {settings.pop_size} x {settings.generations} "
                     f"(seed {settings.seed})")
        try:
            sol = solve_ga(problem, pop_size=settings.pop_size, n_gen=settings.generations,
                           seed=settings.seed, stiffness_only=stiffness_only)
        except InfeasibleError as exc:
            raise InfeasibleError(f"{exc}; {_ga_diagnosis(problem)}") from None
        return sol, _sweeps(problem, sol.x)
    alpha, rail = _grids(problem, settings)
    search = None
    lazy = _lazy_check(problem, settings)
    streamed = _streams(problem, settings, incumbent_mm)
    if progress:
        how = "every" if settings.exhaustive or streamed else "certified search over"
        progress(f"configuration {cfg}: {how} {alpha.size} x {rail.size} x {n} = "
                 f"{alpha.size * rail.size * n / 1e6:.1f} M postures")
    if settings.exhaustive:
        sol, reducer = solve_exact_grid(problem, alpha, rail, stiffness_only=stiffness_only,
                                        refine=False)
    elif streamed:
        sol = _streamed_dp(problem, alpha, rail, stiffness_only, lazy)
    elif lazy is not None:  # the search ranks the postures without the check (same values)
        sol, search = _lazy_solve(problem, alpha, rail, stiffness_only, incumbent_mm, lazy)
        reducer = search.reducer
    else:
        t0 = time.perf_counter()
        obj, alpha_g, l, reducer, stats, search = certified_grid(
            problem, alpha, rail, stiffness_only=stiffness_only, incumbent_mm=incumbent_mm)
        if not obj <= incumbent_mm:
            raise _Beaten(search.info.evaluations)
        sol = dataclasses.replace(_finish(problem, obj, alpha_g, float(rail[l]), alpha, rail,
                                          search.info.evaluations, stats, False, stiffness_only, t0),
                                  certified=True)
    sweeps = _sweeps(problem, sol.x)
    if sweeps and problem.grouping == "shared":
        # the wrist must not wind past its limits along the path: take the best cell of
        # the grid whose sweep fits
        alt = _shared_with_fitting_sweep(problem, reducer.tot, alpha, rail, sol, search, lazy)
        if alt is None:
            raise InfeasibleError(f"configuration {cfg}: {sweeps[0]} (and for every other "
                                  "feasible shared alpha)")
        sol, sweeps = alt, []
    if settings.method == "exact" and settings.refine:
        sol, sweeps = _refined(problem, sol, alpha, rail, stiffness_only, not sweeps, lazy)
    return sol, sweeps


def optimize(job: Job, search: SearchOptions, settings: Settings = Settings(), *,
             stiffness_only: bool = False,
             progress: Callable[[str], None] | None = None) -> OptimizationResult:
    """Best feasible (alpha per group, L) of ``settings.grouping`` by ``settings.method``.

    With ``configuration = "auto"`` every cfx is solved and the best one kept (a path whose
    wrist sweep fits its limits beats one that does not).
    """
    t0 = time.perf_counter()
    configs = _configurations(job, settings)
    step = None if settings.max_alpha_step_deg is None else np.deg2rad(settings.max_alpha_step_deg)
    best: tuple[Solution, PostureProblem, list[str]] | None = None
    failures = []
    beaten: list[int] = []
    evaluations_all = 0
    for cfg in configs:
        problem = PostureProblem(job.replace(configuration=cfg), settings.grouping, search, step)
        # a fitting optimum of another configuration prunes this one's search
        incumbent = best[0].objective_mm if best is not None and not best[2] else np.inf
        try:
            sol, sweeps = _solve_one(problem, settings, stiffness_only, progress, incumbent)
        except _Beaten as exc:
            beaten.append(cfg)
            evaluations_all += exc.evaluations
            if progress:
                progress(f"configuration {cfg}: cannot beat {incumbent:.6f} mm (certified bound)")
            continue
        except InfeasibleError as exc:
            failures.append(str(exc))
            continue
        evaluations_all += sol.evaluations
        if best is None or (not sweeps, -sol.objective_mm) > (not best[2], -best[0].objective_mm):
            best = (sol, problem, sweeps)
    if best is None:  # (nothing is beaten without a best)
        raise InfeasibleError(failures[0] if len(failures) == 1 else
                              "no feasible posture in any configuration; " + " | ".join(failures[:2]))
    sol, problem, sweeps = best
    alpha = problem.point_alpha(sol.x[None])[0]
    ev = evaluate(problem.job, alpha, sol.rail_mm, vectors=True)  # what the Result keeps
    if np.any(ev.status):  # the contract says this cannot happen: never return an infeasible optimum
        raise InfeasibleError("internal error: the optimum is infeasible")
    return OptimizationResult(problem=problem, solution=sol, alpha=alpha, evaluation=ev,
                              settings=settings, configurations_tried=configs,
                              wall_time_s=time.perf_counter() - t0, wrist_sweeps=sweeps,
                              configurations_beaten=beaten, evaluations_all=evaluations_all)


def paper_comparison(job: Job, search: SearchOptions, settings: Settings, *,
                     max_alpha_step_deg: float = 5.0,
                     progress: Callable[[str], None] | None = None) -> list[dict]:
    """The paper's cases solved from one shared table, next to the paper's reported values.

    Rows: stiffness-only minimum, case 1 (shared alpha), case 2 (one alpha per edge), and
    our extension (one alpha per point, free and with a bound on the alpha step).
    """
    rows: list[dict] = []
    base = PostureProblem(job, "shared", search)
    alpha, rail = _grids(base, settings)
    t = time.perf_counter()
    if progress:
        progress(f"paper table: {alpha.size} x {rail.size} x {job.path.n} = "
                 f"{alpha.size * rail.size * job.path.n / 1e6:.1f} M postures")
    table = point_table(base, alpha, rail)
    t_table = time.perf_counter() - t
    cases = [
        ("stiffness_only", "min mean a_k (shared alpha)", "shared", None, True),
        ("shared", "case 1: one alpha for all points", "shared", None, False),
        ("edge", "case 2: one alpha per edge", "edge", None, False),
        ("point", "extension: one alpha per point", "point", None, False),
        ("point_smooth", f"extension: per point, |d alpha| <= {max_alpha_step_deg:g} deg",
         "point", max_alpha_step_deg, False),
    ]
    for key, label, grouping, bound, so in cases:
        p = PostureProblem(job, grouping, search, None if bound is None else np.deg2rad(bound))
        t = time.perf_counter()
        sol = solve_exact(p, table, stiffness_only=so, refine=True)
        a = p.point_alpha(sol.x[None])[0]
        ev = evaluate(job, a, sol.rail_mm, joints=False)
        mine = {"objective_mm": float(ev.mean_abs_a_k_mm) if so else float(ev.objective_mm),
                "mean_abs_a_q_mm": float(ev.mean_abs_a_q_mm),
                "mean_abs_a_k_mm": float(ev.mean_abs_a_k_mm),
                "alpha_deg": np.rad2deg(sol.alpha_group).tolist() if grouping != "point" else None,
                "alpha_deg_range": [float(np.rad2deg(a).min()), float(np.rad2deg(a).max())],
                "rail_mm": sol.rail_mm, "wall_time_s": time.perf_counter() - t,
                "evaluations": int(sol.evaluations), "feasible": bool(np.all(ev.status == 0))}
        rows.append({"case": key, "label": label, "paper": PAPER.get(key), "millpose": mine})
    rows.append({"case": "table", "label": "shared evaluation table",
                 "millpose": {"postures": table.evaluations, "wall_time_s": t_table}})
    return rows

