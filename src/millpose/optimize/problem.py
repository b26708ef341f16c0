"""One problem contract for every solver (pymoo style).

Decision vector ``x = [alpha_1 .. alpha_m, L]`` with one alpha per *group* [rad] and the
rail position [mm]. Groupings: ``shared`` (one alpha, paper 4.1), ``edge`` (one alpha
per path group, paper 4.2), ``point`` (one alpha per CL point, the paper's full n+1
formulation). ``evaluate(X (N, n_var))`` returns the objective ``F (N,)`` (eq. 5) and
constraint values ``G (N, m)``, feasible where every ``G <= 0``:

====  =====================================================================
G[0]  number of unreachable points
G[1]  number of points outside the joint limits
G[2]  number of points with |q5| below the wrist-singularity margin
G[3]  rail travel exceeded [mm]
G[4]  largest change of alpha between neighbouring points minus the bound [deg]
G[5]  number of points where the arm comes closer than the clearance to the
      workpiece plane
G[6]  number of points where two checked collision bodies come closer than the
      collision clearance (millpose.geometry)
====  =====================================================================

One IK configuration holds along the whole path (the job's ``configuration``), so
there are no configuration flips inside a candidate.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from millpose.errormodel import evaluate_summary
from millpose.exceptions import InputError
from millpose.job import Job, SearchOptions

__all__ = ["PostureProblem", "Solution", "GROUPINGS", "CONSTRAINT_NAMES"]

GROUPINGS = ("shared", "edge", "point")
CONSTRAINT_NAMES = ("unreachable", "joint_limit", "wrist_singularity", "rail_range_mm",
                    "alpha_step_deg", "work_plane", "collision")


@dataclasses.dataclass
class Solution:
    """What a solver returns: one alpha per group [rad], the rail [mm], the objective [mm]."""

    alpha_group: np.ndarray  # (m,) [rad]
    rail_mm: float
    objective_mm: float
    evaluations: int  # postures evaluated
    wall_time_s: float
    grid_objective_mm: float  # the grid optimum before refinement (nan for the GA)
    evaluations_exhaustive: int = 0  # what the exhaustive table would have taken (0: n/a)
    certified: bool = False  # the grid optimum came from the certified search

    @property
    def x(self) -> np.ndarray:
        """The decision vector ``[alpha_1 .. alpha_m, L]``."""
        return np.append(self.alpha_group, self.rail_mm)


def wrapped_step(alpha: np.ndarray) -> np.ndarray:
    """|change of alpha| between neighbouring points, on the circle [rad], ``(..., n-1)``."""
    d = np.diff(alpha, axis=-1)
    return np.abs((d + np.pi) % (2 * np.pi) - np.pi)


@dataclasses.dataclass(frozen=True)
class PostureProblem:
    """The decision structure of one job over its search ranges.

    ``max_alpha_step_rad`` bounds the change of alpha between neighbouring points (grouping
    ``point`` only); ``rail_bounds_mm`` are the rail values searched (the search range within
    the rail travel).
    """

    job: Job
    grouping: str = "shared"
    search: SearchOptions = SearchOptions()
    max_alpha_step_rad: float | None = None
    rail_bounds_mm: tuple[float, float] = dataclasses.field(init=False, default=(0.0, 0.0))

    def __post_init__(self) -> None:
        if self.grouping not in GROUPINGS:
            raise InputError(f"grouping must be one of {GROUPINGS}, got {self.grouping!r}")
        step = self.max_alpha_step_rad
        if step is not None and not (np.isfinite(step) and step > 0):
            raise InputError(f"--max-alpha-step-deg must be a positive number, got {np.rad2deg(step)}")
        if step is not None and self.grouping != "point":
            raise InputError("--max-alpha-step-deg bounds the change of alpha between neighbouring "
                             "points: use it with --grouping point")
        object.__setattr__(self, "rail_bounds_mm", self.search.rail_bounds_mm(self.job.cell))

    @property
    def alpha_range_rad(self) -> tuple[float, float]:
        return self.search.alpha_range_rad

    # -- structure ------------------------------------------------------------------------
    @property
    def group_of_point(self) -> np.ndarray:
        """Index of the alpha variable of every CL point, shape (n,)."""
        n = self.job.path.n
        if self.grouping == "shared":
            return np.zeros(n, dtype=int)
        if self.grouping == "edge":
            return self.job.path.group
        return np.arange(n)

    @property
    def group_names(self) -> list[str]:
        if self.grouping == "shared":
            return ["all"]
        if self.grouping == "edge":
            return list(self.job.path.group_names)
        return [f"p{i + 1}" for i in range(self.job.path.n)]

    @property
    def n_groups(self) -> int:
        return len(self.group_names)

    @property
    def n_var(self) -> int:
        return self.n_groups + 1

    @property
    def xl(self) -> np.ndarray:
        return np.array([self.alpha_range_rad[0]] * self.n_groups + [self.rail_bounds_mm[0]])

    @property
    def xu(self) -> np.ndarray:
        return np.array([self.alpha_range_rad[1]] * self.n_groups + [self.rail_bounds_mm[1]])

    def point_alpha(self, X: np.ndarray) -> np.ndarray:
        """Per-point alpha ``(N, n)`` from decision vectors ``X (N, n_var)``."""
        return np.asarray(X)[:, :-1][:, self.group_of_point]

    # -- the contract ---------------------------------------------------------------------
    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != self.n_var:
            raise ValueError(f"Expected `X` to have shape (N, {self.n_var}), got {X.shape}")
        alpha = self.point_alpha(X)
        rail = X[:, -1]
        s = evaluate_summary(self.job, alpha, rail)
        G = np.zeros((X.shape[0], len(CONSTRAINT_NAMES)))
        G[:, 0] = s["n_unreachable"]
        G[:, 1] = s["n_joint_limit"]
        G[:, 2] = s["n_wrist_singularity"]
        lo, hi = self.rail_bounds_mm
        G[:, 3] = np.maximum(0.0, np.maximum(lo - rail, rail - hi))
        if self.max_alpha_step_rad is not None and self.job.path.n > 1:
            G[:, 4] = np.rad2deg(wrapped_step(alpha).max(axis=-1) - self.max_alpha_step_rad)
        else:
            G[:, 4] = -1.0
        G[:, 5] = s["n_work_plane"]
        G[:, 6] = s["n_collision"]
        return s["objective_mm"], G, s

    def feasible(self, G: np.ndarray) -> np.ndarray:
        return np.all(G <= 1e-9, axis=-1)

