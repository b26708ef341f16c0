"""The fused evaluation kernel (numba): IK, feasibility, a_q and a_k of ``B x n`` postures.

Internal: use :func:`millpose.errormodel.evaluate`. Inputs are flat named tuples built once
per job (:func:`millpose.errormodel.evaluate.kernel_inputs`), in the style of pinocchio's
model/data split:

* ``nominal``, ``actual``: :class:`~millpose.robot.kinematics.Chain` of the nominal robot and
  of the robot with its joint-parameter errors; ``geometry`` the OPW constants of the nominal
  arm; ``limits`` the joint limits;
* ``terms``: :class:`RobotTerms`, the joint compliance and the trigonometry of the theta errors;
* ``scene``: :class:`Scene`, the CL frames per rail value, the work frame, the rail travel, the
  tool and the per-point wrenches;
* ``options``: :class:`Options`, configuration, margins, a_q reference and what to write;
* ``bodies``: :class:`~millpose.geometry.kernels.BodyArrays`, the collision world posed per
  rail value (checked after the FK of the nominal frames, only where no other bit is set);
* ``out``: :class:`Outputs`, the preallocated results.

Every :class:`~millpose.errormodel.status.Status` bit is set here, and nowhere else.
Units: mm, rad, N, N mm.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from millpose.errormodel.status import FIRST_BIT_COLUMN, Column, Status
from millpose.geometry.kernels import posture_collides, posture_scratch
from millpose.robot.kernels import (
    attached_jacobian,
    fit_limits,
    fk_frames_cs,
    ik_branch,
    ik_scratch,
    pose_with_alpha,
    rotvec_rel,
)

__all__ = ["RobotTerms", "Scene", "Options", "Outputs", "evaluate_kernel", "SERIAL_BELOW"]

_CACHE = True
SERIAL_BELOW = 50_000  # postures; below this one thread is faster
_njit: Any = njit  # numba's stubs lack the options below
_inner = _njit(cache=_CACHE, no_cpython_wrapper=True, no_cfunc_wrapper=True)

# numba reads module-level integers as compile-time constants (an IntFlag it cannot)
_UNREACHABLE = int(Status.UNREACHABLE)
_JOINT_LIMIT = int(Status.JOINT_LIMIT)
_WRIST_SINGULARITY = int(Status.WRIST_SINGULARITY)
_RAIL_RANGE = int(Status.RAIL_RANGE)
_WORK_PLANE = int(Status.WORK_PLANE)
_COLLISION = int(Status.COLLISION)
_N_BITS = len(Status)
_FIRST_BIT = FIRST_BIT_COLUMN
_SUM_ABS_A_Q = int(Column.SUM_ABS_A_Q)
_SUM_ABS_A_K = int(Column.SUM_ABS_A_K)
_SUM_ERROR = int(Column.SUM_ERROR)
_N_INFEASIBLE = int(Column.N_INFEASIBLE)


class RobotTerms(NamedTuple):
    """Robot constants of the error terms beyond its chains."""

    k_inv: np.ndarray  # (6,) compliance of the actuated axes [rad / (N mm)]
    cos_dtheta: np.ndarray  # (6,) cos of the theta errors
    sin_dtheta: np.ndarray  # (6,)
    actuated_coupled: bool  # actuated axis 3 is q3 + q2 (parallelogram arm)


class Scene(NamedTuple):
    """Cell, tool and path for a set of distinct rail values (``nL``) and ``n`` CL points."""

    T_base_cl: np.ndarray  # (nL, n, 4, 4)
    T_base_work: np.ndarray  # (nL, 4, 4)
    rail_mm: np.ndarray  # (nL,)
    rail_min_mm: float  # the cell's rail travel
    rail_max_mm: float
    T_tool_flange: np.ndarray  # (4, 4)
    p_flange_tcp: np.ndarray  # (3,) TCP in the flange frame [mm]
    wrench_cl: np.ndarray  # (n, 6) [f; m] per CL point, in its CL frame [N, N mm]


class Options(NamedTuple):
    """What is evaluated and what is written."""

    configuration: int  # ABB cfx 0..7
    min_abs_q5_rad: float
    a_q_mode: int  # index into millpose.job.A_Q_REFERENCES: 0 paper, 1 touch_off, 2 none
    clearance_mm: float  # arm to workpiece plane; < 0: no check
    collision_clearance_mm: float  # between collision bodies; < 0: no check (or no pairs)
    error_measure: int  # index into millpose.job.ERROR_MEASURES: 0 paper, 1 depth, 2 in_plane, 3 norm
    store_q: bool  # write the joints to ``Outputs.q``
    store_vectors: bool  # write the error vectors ``Outputs.e_q``, ``e_k``, ``r_q``, ``r_k``
    reduce: bool  # write per-candidate sums (``Outputs.sums``) instead of per-point values


class Outputs(NamedTuple):
    """Preallocated results; arrays that the options do not write may have size 0."""

    q: np.ndarray  # (B, n, 6) serial joints [rad]
    a_q: np.ndarray  # (B, n) [mm], x_cl component of e_q
    a_k: np.ndarray  # (B, n) [mm], x_cl component of e_k
    error: np.ndarray  # (B, n) [mm], the job's error measure of the point
    e_q: np.ndarray  # (B, n, 3) [mm], joint-parameter error in CL axes
    e_k: np.ndarray  # (B, n, 3) [mm], compliance error in CL axes
    r_q: np.ndarray  # (B, n, 3) [rad], rotation vector of the joint-parameter error in CL axes
    r_k: np.ndarray  # (B, n, 3) [rad], rotation vector of the compliance error in CL axes
    status: np.ndarray  # (B, n) uint8 Status bits
    sums: np.ndarray  # (B, N_COLUMNS) zeros, see millpose.errormodel.status.Column


def _scratch(bodies):
    """Per-chunk scratch of the collision check (see the overload below)."""


def _collides(bodies, frames, l, clearance, sc):
    """True when two checked bodies come closer than ``clearance`` (see the overload below)."""


# ``bodies`` is None for a job without a collision check: numba then compiles the kernel without
# the collision code at all (13 s of a 31 s cold compile, measured with numba's compile events),
# and a job with bodies compiles the other specialization when it first needs it.
@overload(_scratch)
def _scratch_impl(bodies):
    if isinstance(bodies, types.NoneType):
        return lambda bodies: 0
    return lambda bodies: posture_scratch(bodies)


@overload(_collides)
def _collides_impl(bodies, frames, l, clearance, sc):
    if isinstance(bodies, types.NoneType):
        return lambda bodies, frames, l, clearance, sc: False

    def impl(bodies, frames, l, clearance, sc):
        return (clearance >= 0.0 and bodies.pairs.shape[0] > 0
                and posture_collides(bodies, frames, l, clearance, sc))
    return impl


@njit(cache=_CACHE, inline="always")
def _below_clearance(frames, T_base_work, clearance):
    """True when the shoulder, elbow, wrist centre or flange comes within ``clearance`` of
    the workpiece plane, or crosses it (its side is +z_work, the tool-approach direction)."""
    for k in (1, 2, 3, 5):  # frame origins 2, 3, 4 (= wrist centre) and 6 (flange)
        d = ((frames[k, 0, 3] - T_base_work[0, 3]) * T_base_work[0, 2]
             + (frames[k, 1, 3] - T_base_work[1, 3]) * T_base_work[1, 2]
             + (frames[k, 2, 3] - T_base_work[2, 3]) * T_base_work[2, 2])
        if d > -clearance:
            return True
    return False


@njit(cache=_CACHE, inline="always")
def _actual_trig(cth, sth, terms, cth_a, sth_a):
    """cos/sin of the actual joint angles theta + d_theta, by angle addition."""
    cdt, sdt = terms.cos_dtheta, terms.sin_dtheta
    for k in range(6):
        cth_a[k] = cth[k] * cdt[k] - sth[k] * sdt[k]
        sth_a[k] = sth[k] * cdt[k] + cth[k] * sdt[k]


@njit(cache=_CACHE, inline="always")
def _tcp_error(Fn, Fa, r, k):
    """Component k of the TCP position error, actual minus nominal, base frame."""
    return ((Fa[k, 0] - Fn[k, 0]) * r[0] + (Fa[k, 1] - Fn[k, 1]) * r[1]
            + (Fa[k, 2] - Fn[k, 2]) * r[2] + (Fa[k, 3] - Fn[k, 3]))


@_inner  # called from the drivers below only: no Python or C entry point (robot/kernels.py)
# 13 parameters: the flat kernel inputs; numba rejects nested tuples in parallel loops
def _evaluate_range(start, stop, nominal, actual, geometry, limits, terms, scene,  # noqa: C901, PLR0913
                    options, bodies, touch_off, lidx, alpha, out):
    """Postures ``start..stop-1`` of the flattened ``B x n`` batch (see :func:`evaluate_kernel`)."""
    n = alpha.shape[1]
    cfx = options.configuration
    min_abs_q5 = options.min_abs_q5_rad
    clearance = options.clearance_mm
    mode = options.a_q_mode
    measure = options.error_measure
    T_tool_flange, r_tcp = scene.T_tool_flange, scene.p_flange_tcp
    # per-chunk scratch: nothing is allocated per posture
    T_base_flange = np.empty((4, 4))
    W = np.empty((4, 4))
    q = np.empty(6)
    s = ik_scratch()
    cth, sth = s.cth, s.sth
    cth_a, sth_a = np.empty(6), np.empty(6)
    frames = np.empty((6, 4, 4))
    frames_act = np.empty((6, 4, 4))
    f0 = np.empty((6, 4, 4))
    f0a = np.empty((6, 4, 4))
    T_base_flange0 = np.empty((4, 4))
    q0 = np.empty(6)
    M = np.empty((3, 3))
    Rbt = np.empty((3, 3))
    xcl, ycl, zcl = np.empty(3), np.empty(3), np.empty(3)
    pn = np.empty(3)
    dl = np.empty(3)
    vq, vk = np.empty(3), np.empty(3)
    wq, wk = np.empty(3), np.empty(3)
    dqa = np.empty(6)
    Jv = np.empty((3, 6))
    Jw = np.empty((3, 6))
    fb, mb = np.empty(3), np.empty(3)
    collision = options.collision_clearance_mm
    sc = _scratch(bodies)
    a_prev, ca, sa = math.nan, 1.0, 0.0
    # the touch-off posture depends on (alpha, rail) only: kept for the next postures of the
    # same candidate row (one alpha for all points) instead of solved again at every point
    e0 = np.empty(3)
    st0 = 0
    alpha0, l0 = np.nan, -1
    for flat in range(start, stop):
        b = flat // n
        i = flat - b * n
        l = lidx[b]
        T_base_work = scene.T_base_work[l]
        if alpha[b, i] != a_prev:  # one alpha along a shared or per-edge row: cos/sin once
            a_prev = alpha[b, i]
            ca, sa = math.cos(a_prev), math.sin(a_prev)
        pose_with_alpha(scene.T_base_cl[l, i], ca, sa, T_tool_flange, W, T_base_flange)  # eq. 4
        st = 0
        rail = scene.rail_mm[l]
        if rail < scene.rail_min_mm or rail > scene.rail_max_mm:
            st |= _RAIL_RANGE
        if not ik_branch(nominal, geometry, T_base_flange, cfx, q, s):
            st |= _UNREACHABLE
        if not fit_limits(q, limits):
            st |= _JOINT_LIMIT
        if abs(q[4]) < min_abs_q5:
            st |= _WRIST_SINGULARITY
        _actual_trig(cth, sth, terms, cth_a, sth_a)
        fk_frames_cs(nominal, cth, sth, frames)
        fk_frames_cs(actual, cth_a, sth_a, frames_act)
        if clearance >= 0.0 and _below_clearance(frames, T_base_work, clearance):
            st |= _WORK_PLANE
        # the bodies only where nothing cheaper already failed: an unreachable posture's
        # joints are a stretched guess, and one infeasible bit is enough for the optimizer
        if st == 0 and _collides(bodies, frames, l, collision, sc):
            st |= _COLLISION
        Fn = frames[5]  # T_base_flange through the nominal model
        Fa = frames_act[5]  # ... through the actual model (with the joint-parameter errors)
        # CL axes in the base frame: R_base_cl = R_base_flange R_flange_tool Rz(alpha)
        for k in range(3):
            for j in range(3):
                Rbt[k, j] = (Fn[k, 0] * T_tool_flange[j, 0] + Fn[k, 1] * T_tool_flange[j, 1]
                             + Fn[k, 2] * T_tool_flange[j, 2])
        for k in range(3):
            xcl[k] = ca * Rbt[k, 0] + sa * Rbt[k, 1]
            ycl[k] = -sa * Rbt[k, 0] + ca * Rbt[k, 1]
            zcl[k] = Rbt[k, 2]
            pn[k] = Fn[k, 0] * r_tcp[0] + Fn[k, 1] * r_tcp[1] + Fn[k, 2] * r_tcp[2] + Fn[k, 3]
        # ---- e_q (eqs. 6-8): the position error in base axes, vq ---------------------------
        if mode == 0:
            # delta (flange frame) carried to the CL point and to the workpiece origin;
            # the flange translation error cancels in the difference: vq = delta x (p - p_work)
            rotvec_rel(Fn, Fa, M, dl)
            d0 = Fn[0, 0] * dl[0] + Fn[0, 1] * dl[1] + Fn[0, 2] * dl[2]
            d1 = Fn[1, 0] * dl[0] + Fn[1, 1] * dl[1] + Fn[1, 2] * dl[2]
            d2 = Fn[2, 0] * dl[0] + Fn[2, 1] * dl[1] + Fn[2, 2] * dl[2]
            ex, ey, ez = (pn[0] - T_base_work[0, 3], pn[1] - T_base_work[1, 3],
                          pn[2] - T_base_work[2, 3])
            vq[0], vq[1], vq[2] = d1 * ez - d2 * ey, d2 * ex - d0 * ez, d0 * ey - d1 * ex
            # the work frame was located in the same flange error: no relative rotation
            wq[0], wq[1], wq[2] = 0.0, 0.0, 0.0
        else:
            for k in range(3):
                vq[k] = _tcp_error(Fn, Fa, r_tcp, k)
            if options.store_vectors:
                # the flange's rotation error, base axes (touch-off locates the origin only)
                rotvec_rel(Fn, Fa, M, dl)
                for k in range(3):
                    wq[k] = Fn[k, 0] * dl[0] + Fn[k, 1] * dl[1] + Fn[k, 2] * dl[2]
            if touch_off is not None:  # a_q_mode 1 (numba prunes this branch when it is None)
                # touch-off posture: the tool stands on the work frame as on a CL frame.
                # (IK + status + FK are written out as for the CL posture above: folding both
                # into one helper made the whole kernel 20 % slower, measured with
                # benchmarks/bench_evaluate.py.)
                if alpha[b, i] != alpha0 or l != l0:
                    alpha0, l0 = alpha[b, i], l
                    st0 = 0
                    pose_with_alpha(T_base_work, ca, sa, T_tool_flange, W, T_base_flange0)
                    if not ik_branch(nominal, geometry, T_base_flange0, cfx, q0, s):
                        st0 |= _UNREACHABLE
                    # the touch-off posture must be one the robot can take, too
                    if not fit_limits(q0, limits):
                        st0 |= _JOINT_LIMIT
                    if abs(q0[4]) < min_abs_q5:
                        st0 |= _WRIST_SINGULARITY
                    _actual_trig(cth, sth, terms, cth_a, sth_a)
                    fk_frames_cs(nominal, cth, sth, f0)
                    fk_frames_cs(actual, cth_a, sth_a, f0a)
                    if clearance >= 0.0 and _below_clearance(f0, T_base_work, clearance):
                        st0 |= _WORK_PLANE
                    for k in range(3):
                        e0[k] = _tcp_error(f0[5], f0a[5], r_tcp, k)
                st |= st0
                for k in range(3):
                    vq[k] -= e0[k]
        # ---- e_k (eqs. 9-11): D = J_cl K^-1 J_cl^T w, translation in base axes, vk ----------
        attached_jacobian(frames, nominal.sign, terms.actuated_coupled, pn, Jv, Jw)
        w = scene.wrench_cl[i]
        for k in range(3):
            fb[k] = xcl[k] * w[0] + ycl[k] * w[1] + zcl[k] * w[2]
            mb[k] = xcl[k] * w[3] + ycl[k] * w[4] + zcl[k] * w[5]
        vk[0], vk[1], vk[2] = 0.0, 0.0, 0.0
        for j in range(6):
            tau = (Jv[0, j] * fb[0] + Jv[1, j] * fb[1] + Jv[2, j] * fb[2]
                   + Jw[0, j] * mb[0] + Jw[1, j] * mb[1] + Jw[2, j] * mb[2])
            dq = tau * terms.k_inv[j]
            dqa[j] = dq
            vk[0] += Jv[0, j] * dq
            vk[1] += Jv[1, j] * dq
            vk[2] += Jv[2, j] * dq
        # ---- both in CL axes; a_q, a_k are their x components (depth of cut) -------------
        aq = xcl[0] * vq[0] + xcl[1] * vq[1] + xcl[2] * vq[2]
        ak = xcl[0] * vk[0] + xcl[1] * vk[1] + xcl[2] * vk[2]
        if measure == 0:  # paper, eq. 5
            err = abs(aq) + abs(ak)
        elif measure == 1:  # depth
            err = abs(aq + ak)
        else:
            sy = ycl[0] * (vq[0] + vk[0]) + ycl[1] * (vq[1] + vk[1]) + ycl[2] * (vq[2] + vk[2])
            sz = 0.0
            if measure == 3:  # norm
                sz = zcl[0] * (vq[0] + vk[0]) + zcl[1] * (vq[1] + vk[1]) + zcl[2] * (vq[2] + vk[2])
            err = math.sqrt((aq + ak) ** 2 + sy * sy + sz * sz)  # in_plane (x, y) or norm
        if options.reduce:
            # row sums; rows never straddle two chunks
            sums = out.sums
            sums[b, _SUM_ABS_A_Q] += abs(aq)
            sums[b, _SUM_ABS_A_K] += abs(ak)
            sums[b, _SUM_ERROR] += err
            if st != 0:
                sums[b, _N_INFEASIBLE] += 1.0
                for bit in range(_N_BITS):
                    if st & (1 << bit):
                        sums[b, _FIRST_BIT + bit] += 1.0
            continue
        out.a_q[b, i] = aq
        out.a_k[b, i] = ak
        out.error[b, i] = err
        out.status[b, i] = st
        if options.store_q:
            for k in range(6):
                out.q[b, i, k] = q[k]
        if options.store_vectors:
            for k, axis in enumerate((xcl, ycl, zcl)):
                out.e_q[b, i, k] = axis[0] * vq[0] + axis[1] * vq[1] + axis[2] * vq[2]
                out.e_k[b, i, k] = axis[0] * vk[0] + axis[1] * vk[1] + axis[2] * vk[2]
            # the deflection's rotation, Jw K^-1 J^T w (base axes), then both in CL axes
            for k in range(3):
                wk[k] = (Jw[k, 0] * dqa[0] + Jw[k, 1] * dqa[1] + Jw[k, 2] * dqa[2]
                         + Jw[k, 3] * dqa[3] + Jw[k, 4] * dqa[4] + Jw[k, 5] * dqa[5])
            for k, axis in enumerate((xcl, ycl, zcl)):
                out.r_q[b, i, k] = axis[0] * wq[0] + axis[1] * wq[1] + axis[2] * wq[2]
                out.r_k[b, i, k] = axis[0] * wk[0] + axis[1] * wk[1] + axis[2] * wk[2]


@njit(cache=_CACHE, parallel=True)
def evaluate_kernel(nominal, actual, geometry, limits, terms, scene, options, bodies, touch_off,  # noqa: PLR0913
                    lidx, alpha, out):
    """Full evaluation of ``B x n`` postures: IK, feasibility, a_q and a_k.

    ``lidx (B,)`` is the rail index (into ``scene``) of each candidate row, ``alpha (B, n)``
    its tool rotations [rad], ``bodies`` the collision world
    (:class:`~millpose.geometry.kernels.BodyArrays`, posed per rail index like ``scene``).
    ``touch_off`` is True for ``options.a_q_mode`` 1 (touch-off), else None: numba then
    compiles the kernel without the touch-off posture (its IK, limits and both FKs, 1 s of a
    cold compile), and a touch-off job compiles the other specialization when it first needs it.
    Writes ``out`` as ``options`` say.
    """
    B, n = alpha.shape
    total = B * n
    if total <= SERIAL_BELOW:
        # small batches: waking the thread pool costs more than it saves
        # np.int64(0), not 0: a literal would compile the whole range a second time
        _evaluate_range(np.int64(0), total, nominal, actual, geometry, limits, terms, scene, options,
                        bodies, touch_off, lidx, alpha, out)
        return
    # chunks of whole rows (candidates) when reducing, so that row sums need no
    # synchronisation; chunks of postures otherwise (one long row is split too). One prange
    # loop: each compiles a copy of the kernel.
    rows = options.reduce
    n_chunks = min(B, 512) if rows else min(total // 256 + 1, 512)
    for c in prange(n_chunks):
        if rows:
            s, e = (B * c) // n_chunks * n, (B * (c + 1)) // n_chunks * n
        else:
            s, e = (total * c) // n_chunks, (total * (c + 1)) // n_chunks
        _evaluate_range(s, e, nominal, actual, geometry, limits, terms, scene, options, bodies,
                        touch_off, lidx, alpha, out)
