"""The paper's two machining-error terms for any posture, batched (sections 2-3).

* ``a_q`` (eqs. 6-8): error along x_cl from the joint-parameter errors. The commanded
  joints come from the nominal model's IK; the actual pose is the same joints through
  the model with the errors added. Reference modes (``a_q_reference``):

  - ``paper``: the flange error ``E_D_E = [d; delta]`` (eq. 6; ``delta`` the rotation
    vector of ``R_nominal^T R_actual``) is carried by the velocity adjoint to the CL
    point (eq. 7) and to the workpiece origin, and ``a_q`` is the x_cl component of
    the difference (eq. 8: the workpiece origin was located with the tool, so its
    error is taken away). Both displacements are expressed in the CL axes before
    they are subtracted (a literal component-wise subtraction of a W-frame and a
    CL-frame vector would mix axes wherever x_work differs from x_cl). To first
    order the difference is ``delta x (r_cl - r_work)``: the flange translation
    error cancels.
  - ``touch_off``: a separate posture puts the TCP on the workpiece origin, the tool
    standing on the work frame as it stands on a CL frame (eq. 4 with T_work_cl = I:
    ``T_base_flange0 = T_base_work (T_flange_tool Rz(alpha_i))^-1``, same L and
    configuration); ``a_q = x_cl . (e_i - e_0)`` with e the exact TCP position errors.
    The work frame here is :attr:`~millpose.job.Job.T_work_datum`, z along the tools'
    approach (a z-up CAM frame is turned over), as in the work-plane check.
  - ``none``: ``a_q = x_cl . e_i``.

* ``a_k`` (eqs. 9-11): x_cl component of the CL-frame deflection under the milling
  wrench of each point, ``D = J_cl K^-1 J_cl^T wrench_cl``, with ``J_cl`` the Jacobian of
  the CL frame with respect to the actuated axes and ``K = diag(k_1..k_6)``.

The objective of eq. 5 is ``mean|a_q| + mean|a_k|`` over the CL points.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from millpose.errormodel import _kernel as K
from millpose.errormodel.status import STATUS_NAMES, Column
from millpose.exceptions import InputError
from millpose.geometry.world import CollisionWorld, build_world, kernel_bodies
from millpose.job import A_Q_REFERENCES, ERROR_MEASURES, Job
from millpose.robot.kinematics import chain, kernel_limits, opw_geometry
from millpose.transforms import inv

__all__ = ["Evaluation", "evaluate", "evaluate_summary", "error_measure", "kernel_cached",
           "COMPILE_SECONDS"]

#: How long the first call compiles the kernels on a cold numba cache, measured with numba's
#: compile events (benchmarks/profile_cold.py) on this project's 2-core machine: for the paper
#: preset 8.6-9.2 s CPU of compilation (12.8-13.4 s wall while the machine was shared at load 6.5;
#: 11.2-12.0 s CPU before the internal kernels lost their Python entry points and the touch-off
#: posture its place in jobs that do not use it); a touch-off job about 1 s more, and about 13 s
#: more for the first job with collision bodies.
COMPILE_SECONDS = 10


def kernel_cached() -> bool | None:
    """Whether the compiled kernel is in numba's cache (its first call then loads it in well
    under a second), False when the first call will compile it, None when numba does not say.

    Reads the cache index of the dispatcher as numba does before compiling (its source stamp
    must match); relies on numba's internal cache objects, hence None when they change."""
    try:
        index = K.evaluate_kernel._cache._cache_file._load_index()  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001 - numba internals: no answer rather than a failure
        return None
    return bool(index) or bool(K.evaluate_kernel.signatures)


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """Per-point results for a batch of candidates; shapes ``(..., n)`` unless noted.

    Attributes
    ----------
    q : ndarray, shape (..., n, 6), or None
        Serial joints [rad] (None when not requested).
    status : ndarray of uint8
        :class:`~millpose.errormodel.status.Status` bits per point; 0 = feasible.
    a_q_mm, a_k_mm : ndarray
        The two error terms along x_cl [mm] (the x components of the vectors).
    error_mm : ndarray
        The job's error measure of every point [mm]; its mean is the objective.
    error_q_mm, error_k_mm : ndarray, shape (..., n, 3), or None
        The full error vectors of the two terms in the CL axes [mm] (when requested).
    rotation_q_rad, rotation_k_rad : ndarray, shape (..., n, 3), or None
        The orientation errors of the two terms, rotation vectors in the CL axes [rad] (when
        requested): the actual CL frame is ``R_cl Exp(r)`` to first order. For ``a_q_reference
        = "paper"`` the joint-parameter term has none (the work frame was located in the same
        flange error, so only positions relative to its origin err); for ``touch_off`` and
        ``none`` it is the flange's rotation error (touching off locates the origin, not the
        axes). The compliance term's is ``J_w K^-1 J^T wrench`` (eq. 10, its rotation rows).
    """

    q: np.ndarray | None
    status: np.ndarray
    a_q_mm: np.ndarray
    a_k_mm: np.ndarray
    error_mm: np.ndarray
    error_q_mm: np.ndarray | None = None
    error_k_mm: np.ndarray | None = None
    rotation_q_rad: np.ndarray | None = None
    rotation_k_rad: np.ndarray | None = None

    @property
    def feasible(self) -> np.ndarray:
        return self.status == 0

    @property
    def mean_abs_a_q_mm(self) -> np.ndarray:
        return np.mean(np.abs(self.a_q_mm), axis=-1)

    @property
    def mean_abs_a_k_mm(self) -> np.ndarray:
        return np.mean(np.abs(self.a_k_mm), axis=-1)

    @property
    def objective_mm(self) -> np.ndarray:
        """The mean of the error measure [mm]: eq. 5, ``mean|a_q| + mean|a_k|``, by default."""
        return np.mean(self.error_mm, axis=-1)


def error_measure(name: str, error_q_mm: np.ndarray, error_k_mm: np.ndarray) -> np.ndarray:
    """The per-point error measure ``name`` (see :data:`millpose.job.ERROR_MEASURES`) of the
    error vectors ``(..., 3)`` in CL axes [mm] -> ``(...)`` [mm]. The kernel computes the same."""
    e_q, e_k = np.asarray(error_q_mm, dtype=float), np.asarray(error_k_mm, dtype=float)
    if name == "paper":
        return np.abs(e_q[..., 0]) + np.abs(e_k[..., 0])
    total = e_q + e_k
    if name == "depth":
        return np.abs(total[..., 0])
    if name == "in_plane":
        return np.linalg.norm(total[..., :2], axis=-1)
    if name == "norm":
        return np.linalg.norm(total, axis=-1)
    raise ValueError(f"`error_measure` must be one of {ERROR_MEASURES}, got {name!r}")


def _robot_inputs(job: Job) -> tuple:
    """The robot's kernel inputs: nominal and actual chains, OPW geometry, limits, terms, and
    the collision world (None without the check); built once per robot (a search evaluates
    thousands of sub-jobs of one job)."""
    key = (id(job.robot), job.collision_check)
    hit = _INPUTS.get(key)
    if hit is None or hit[0] is not job.robot:
        if len(_INPUTS) >= 16:
            _INPUTS.clear()
        hit = _INPUTS[key] = (job.robot, _build_robot_inputs(job))
    inputs = hit[1]
    return inputs[:-1] + ((_world(job) if job.collision_check else None),)


_INPUTS: dict[tuple[int, bool], tuple] = {}  # (robot id, check) -> (robot, its inputs)


def _build_robot_inputs(job: Job) -> tuple:
    robot = job.robot
    if robot.stiffness_Nmm_per_rad is None:
        raise InputError(
            f"robot {robot.name!r} has no joint stiffness: give `stiffness_Nm_per_rad` for every "
            "[[joint]] of the robot file or `joint_stiffness_Nm_per_rad` in the job's [robot]")
    d_theta = robot.dh_error[:, 3]
    terms = K.RobotTerms(k_inv=1.0 / robot.stiffness_Nmm_per_rad, cos_dtheta=np.cos(d_theta),
                         sin_dtheta=np.sin(d_theta),
                         actuated_coupled=robot.coupling == "parallelogram_23")
    world = _world(job) if job.collision_check else None
    return (chain(robot), chain(robot, actual=True), opw_geometry(robot), kernel_limits(robot),
            terms, world)


_WORLDS: dict[tuple[int, int, int], tuple] = {}  # (robot, tool, cell) ids -> (them, world)


def _world(job: Job) -> CollisionWorld:
    """The job's collision world, built once per robot, tool and cell (the search evaluates
    thousands of sub-jobs that share them); the cache holds the objects, so their ids stay theirs."""
    key = (id(job.robot), id(job.tool), id(job.cell))
    hit = _WORLDS.get(key)
    if hit is None:
        if len(_WORLDS) >= 16:
            _WORLDS.clear()
        hit = _WORLDS[key] = ((job.robot, job.tool, job.cell),
                              build_world(job.robot, job.tool, job.cell))
    return hit[1]


def _bodies(job: Job, world: CollisionWorld | None, rails_mm: np.ndarray):
    """The collision world posed at the rail values (None when off or without pairs: the kernel
    is then compiled without the check)."""
    if world is None or world.n_pairs == 0:
        return None
    return kernel_bodies(world, job.cell, job.tool.T_flange_tool, rails_mm)


def _scene(job: Job, rails_mm: np.ndarray) -> K.Scene:
    """The cell, tool and path at a set of distinct rail values ``(nL,)``."""
    T_base_work = job.cell.T_base_work(rails_mm)  # (nL, 4, 4)
    T_base_cl = T_base_work[:, None] @ job.path.T_work_cl[None]  # (nL, n, 4, 4)
    # the kernel's work frame is the datum: z along the tools' approach (touch-off, work plane)
    T_base_work = T_base_work @ job.T_work_datum
    lo, hi = job.cell.rail_range_mm
    return K.Scene(T_base_cl=np.ascontiguousarray(T_base_cl),
                   T_base_work=np.ascontiguousarray(T_base_work),
                   rail_mm=np.ascontiguousarray(rails_mm, dtype=float),
                   rail_min_mm=float(lo), rail_max_mm=float(hi),
                   T_tool_flange=np.ascontiguousarray(inv(job.tool.T_flange_tool)),
                   p_flange_tcp=np.ascontiguousarray(job.tool.T_flange_tool[:3, 3]),
                   wrench_cl=np.ascontiguousarray(job.wrench_cl))


def _options(job: Job, *, store_q: bool, store_vectors: bool, reduce: bool) -> K.Options:
    c = job.work_plane_clearance_mm
    return K.Options(configuration=int(job.configuration), min_abs_q5_rad=float(job.min_abs_q5_rad),
                     a_q_mode=A_Q_REFERENCES.index(job.a_q_reference),
                     clearance_mm=-1.0 if c is None else float(c),
                     collision_clearance_mm=float(job.collision_clearance_mm) if job.collision_check
                     else -1.0,
                     error_measure=ERROR_MEASURES.index(job.error_measure), store_q=store_q,
                     store_vectors=store_vectors, reduce=reduce)


class _Rows:
    """Rows of a broadcast view flattened over its batch axes, without a full copy."""

    def __init__(self, view: np.ndarray, batch: tuple):
        if batch == ():  # a single candidate
            view, batch = view[None], (1,)
        self.view, self.batch = view, batch
        self.size = int(np.prod(batch, dtype=np.int64))

    def take(self, rows: np.ndarray) -> np.ndarray:
        """The given flat rows, in that order."""
        return self.view[np.unravel_index(rows, self.batch)]


def _candidates(job: Job, alpha, rail_mm) -> tuple[_Rows, _Rows, tuple]:
    """Candidates as lazily flattened rows: alpha ``(B, n)``, rail ``(B,)``, and the batch shape."""
    n = job.path.n
    alpha = np.asarray(alpha, dtype=float)
    rail = np.asarray(rail_mm, dtype=float)
    if alpha.ndim == 0:
        alpha = np.broadcast_to(alpha, (n,))
    if alpha.shape[-1] not in (1, n):
        raise ValueError(
            f"Expected `alpha` to broadcast to (..., {n}) (one value per CL point), got {alpha.shape}")
    if not (np.all(np.isfinite(alpha)) and np.all(np.isfinite(rail))):
        raise InputError("`alpha` and `rail_mm` must be finite numbers")
    batch = np.broadcast_shapes(alpha.shape[:-1], rail.shape)
    A = np.broadcast_to(alpha, batch + (n,))
    L = np.broadcast_to(rail, batch)
    return _Rows(A, batch), _Rows(L, batch), batch


def _run(job: Job, robot_inputs: tuple, A: np.ndarray, L: np.ndarray, *, store_q: bool = False,
         store_vectors: bool = False, reduce: bool = False) -> K.Outputs:
    """One kernel call on candidate rows ``A (B, n)``, ``L (B,)``."""
    rails, lidx = np.unique(L, return_inverse=True)
    B, n = A.shape
    per_point = (0, 0) if reduce else (B, n)
    vectors = (B, n, 3) if store_vectors else (0, 0, 3)
    out = K.Outputs(q=np.empty((B, n, 6) if store_q else (0, 0, 6)),
                    a_q=np.empty(per_point), a_k=np.empty(per_point), error=np.empty(per_point),
                    e_q=np.empty(vectors), e_k=np.empty(vectors),
                    r_q=np.empty(vectors), r_k=np.empty(vectors),
                    status=np.empty(per_point, dtype=np.uint8),
                    sums=np.zeros((B if reduce else 0, len(Column))))
    nominal, actual, geometry, limits, terms, world = robot_inputs
    K.evaluate_kernel(nominal, actual, geometry, limits, terms, _scene(job, rails),
                      _options(job, store_q=store_q, store_vectors=store_vectors, reduce=reduce),
                      _bodies(job, world, rails), True if job.a_q_reference == "touch_off" else None,
                      lidx.astype(np.int64).ravel(),
                      np.ascontiguousarray(A), out)
    return out


def evaluate(job: Job, alpha, rail_mm, *, joints: bool = True, vectors: bool = False) -> Evaluation:
    """Evaluate candidates: joints, feasibility and both error terms at every CL point.

    Parameters
    ----------
    alpha : array_like, broadcastable to (..., n)
        Tool rotation about z_tool at each CL point [rad] (paper eq. 3).
    rail_mm : array_like, broadcastable to (...)
        Rail position L [mm] (paper eq. 2).
    joints : bool
        Also return the joint solutions (costs memory for large batches).
    vectors : bool
        Also return the error vectors ``error_q_mm``, ``error_k_mm`` and the rotation vectors
        ``rotation_q_rad``, ``rotation_k_rad``, all in the CL axes.
    """
    A, L, batch = _candidates(job, alpha, rail_mm)
    rows = np.arange(A.size)
    out = _run(job, _robot_inputs(job), A.take(rows), L.take(rows), store_q=joints,
               store_vectors=vectors)
    n = job.path.n
    return Evaluation(q=out.q.reshape(batch + (n, 6)) if joints else None,
                      status=out.status.reshape(batch + (n,)),
                      a_q_mm=out.a_q.reshape(batch + (n,)), a_k_mm=out.a_k.reshape(batch + (n,)),
                      error_mm=out.error.reshape(batch + (n,)),
                      error_q_mm=out.e_q.reshape(batch + (n, 3)) if vectors else None,
                      error_k_mm=out.e_k.reshape(batch + (n, 3)) if vectors else None,
                      rotation_q_rad=out.r_q.reshape(batch + (n, 3)) if vectors else None,
                      rotation_k_rad=out.r_k.reshape(batch + (n, 3)) if vectors else None)


def evaluate_summary(job: Job, alpha, rail_mm, *, chunk_postures: int = 1 << 21
                     ) -> dict[str, np.ndarray]:
    """Per-candidate means with memory bounded by chunking.

    Returns a dict of arrays of the batch shape: ``mean_abs_a_q_mm``, ``mean_abs_a_k_mm``,
    ``objective_mm`` (the mean of the job's error measure), ``n_infeasible`` (points with any
    status bit), ``status_any`` (OR of the status bits over the points) and ``n_<name>``
    (points with that bit, for every name of :data:`~millpose.errormodel.status.STATUS_NAMES`).
    """
    A, L, batch = _candidates(job, alpha, rail_mm)
    B, n = A.size, job.path.n
    rows = max(1, chunk_postures // n)
    sums = np.empty((B, len(Column)))
    robot_inputs = _robot_inputs(job)
    # candidates grouped by rail value: the kernel then reuses each rail's CL poses from
    # cache (a 1-mm map holds 1301 of them, 8 kB each for 62 points)
    order = np.argsort(L.take(np.arange(B)), kind="stable")
    for s in range(0, B, rows):
        idx = order[s:s + rows]
        sums[idx] = _run(job, robot_inputs, A.take(idx), L.take(idx), reduce=True).sums
    result = {"mean_abs_a_q_mm": (sums[:, Column.SUM_ABS_A_Q] / n).reshape(batch),
              "mean_abs_a_k_mm": (sums[:, Column.SUM_ABS_A_K] / n).reshape(batch),
              "objective_mm": (sums[:, Column.SUM_ERROR] / n).reshape(batch)}
    result["n_infeasible"] = np.rint(sums[:, Column.N_INFEASIBLE]).astype(np.int64).reshape(batch)
    status_any = np.zeros(B, dtype=np.uint8)
    for name, bit in STATUS_NAMES.items():
        count = np.rint(sums[:, Column[f"N_{bit.name}"]]).astype(np.int64)
        status_any[count > 0] |= np.uint8(bit)
        result[f"n_{name}"] = count.reshape(batch)
    result["status_any"] = status_any.reshape(batch)
    return result
