"""Compiled per-pose primitives (numba): FK, closed-form IK, limits, Jacobian, pose algebra.

Users call :mod:`millpose.robot.kinematics`; compiled kernels built on these primitives
(:mod:`millpose.errormodel`) call them directly.

Every function here works on one pose with preallocated outputs, so that the batched
drivers (``prange`` loops over a flattened batch) allocate nothing per pose. Units:
mm, rad. Inputs are the named tuples of :mod:`millpose.robot.kinematics`, built once per
model (pinocchio's model/data split): ``chain`` is a :class:`~millpose.robot.kinematics.Chain`
(DH table ``dh (6, 4)`` with rows ``[gamma_prev, a_prev, d, theta_offset]`` of the nominal or
the actual robot, cos/sin of its twists, joint signs), ``geometry`` an
:class:`~millpose.robot.kinematics.OPWGeometry` of the nominal arm, ``q`` serial joint
coordinates with ``theta = sign * q + theta_offset``.

Functions of more than a few branches are the compiled kernel itself; they are exempt from
the complexity limit (``noqa: C901``), measured instead by ``benchmarks/bench_evaluate.py``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numba import njit, prange

_CACHE = True
# Helpers called only from other compiled code: numba builds them no Python (CPython-ABI) and no
# C entry point (unboxing the named tuples is much code): 0.8 s less CPU of an 8.3 s cold compile
# of the evaluation kernel, measured with benchmarks/profile_cold.py. (Any: numba's stubs lack
# these options.)
_njit: Any = njit
_inner = _njit(cache=_CACHE, no_cpython_wrapper=True, no_cfunc_wrapper=True)
REACH_TOL = 1e-9  # relative slack on the elbow cosine before a pose counts as out of reach


class IKScratch(NamedTuple):
    """Per-thread scratch of :func:`ik_branch`: joint angles, wrist matrix, cos/sin of theta."""

    th: np.ndarray  # (6,)
    M: np.ndarray  # (3, 3)
    cth: np.ndarray  # (6,)
    sth: np.ndarray  # (6,)


@njit(cache=_CACHE, inline="always")
def wrap(x):
    """Wrap an angle to (-pi, pi]."""
    return x - 2.0 * math.pi * math.ceil((x - math.pi) / (2.0 * math.pi))


@njit(cache=_CACHE, inline="always")
def _rot_link(R, cg, sg, ct, st):
    """``R @ Rx(gamma) Rz(theta)`` from cos/sin; the rotation part of one MDH link.

    ``R`` is a 3x3 rotation as a row-major 9-tuple (registers, not memory)."""
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    # Rx(gamma) Rz(theta) = [[ct, -st, 0], [cg st, cg ct, -sg], [sg st, sg ct, cg]]
    L00, L01 = ct, -st
    L10, L11, L12 = cg * st, cg * ct, -sg
    L20, L21, L22 = sg * st, sg * ct, cg
    return (R00 * L00 + R01 * L10 + R02 * L20, R00 * L01 + R01 * L11 + R02 * L21,
            R01 * L12 + R02 * L22,
            R10 * L00 + R11 * L10 + R12 * L20, R10 * L01 + R11 * L11 + R12 * L21,
            R11 * L12 + R12 * L22,
            R20 * L00 + R21 * L10 + R22 * L20, R20 * L01 + R21 * L11 + R22 * L21,
            R21 * L12 + R22 * L22)


_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@njit(cache=_CACHE)
def fk_frames(chain, q, frames):
    """Poses of frames 1..6 in the base frame: ``frames (6, 4, 4)``."""
    cth = np.empty(6)
    sth = np.empty(6)
    for i in range(6):
        th = chain.sign[i] * q[i] + chain.dh[i, 3]
        cth[i], sth[i] = math.cos(th), math.sin(th)
    fk_frames_cs(chain, cth, sth, frames)


@_inner
def fk_frames_cs(chain, cth, sth, frames):
    """:func:`fk_frames` from precomputed cos/sin of the joint angles."""
    # running product, written out to avoid temporary allocations
    R = _IDENTITY
    px, py, pz = 0.0, 0.0, 0.0
    P, cgam, sgam = chain.dh, chain.cos_gamma, chain.sin_gamma
    for i in range(6):
        cg, sg = cgam[i], sgam[i]
        a = P[i, 1]
        d = P[i, 2]
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
        # link translation [a, -sg d, cg d] in the previous frame, then its rotation
        px += R00 * a - R01 * sg * d + R02 * cg * d
        py += R10 * a - R11 * sg * d + R12 * cg * d
        pz += R20 * a - R21 * sg * d + R22 * cg * d
        R = _rot_link(R, cg, sg, cth[i], sth[i])
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
        F = frames[i]
        F[0, 0], F[0, 1], F[0, 2], F[0, 3] = R00, R01, R02, px
        F[1, 0], F[1, 1], F[1, 2], F[1, 3] = R10, R11, R12, py
        F[2, 0], F[2, 1], F[2, 2], F[2, 3] = R20, R21, R22, pz
        F[3, 0], F[3, 1], F[3, 2], F[3, 3] = 0.0, 0.0, 0.0, 1.0


@_inner
def ik_branch(chain, g, T_base_flange, cfx, q, s):  # noqa: C901 (the compiled kernel)
    """Closed-form IK of configuration ``cfx`` (0..7) with the OPW geometry ``g``; writes
    serial ``q (6,)``.

    Also writes ``s.cth, s.sth (6,)``: cos/sin of the DH joint angles, which the IK has at
    hand, so that forward kinematics at the solution needs no trigonometry. ``s`` is an
    :class:`IKScratch` (``th (6,)``, ``M (3, 3)`` are scratch). The bits of ``cfx`` are
    ABB's: 4 = wrist centre behind axis 1, 2 = behind the lower arm, 1 = axis 5 negative.
    Returns False when the pose is out of reach (q is then the solution at the clipped
    elbow angle).
    """
    Tb = T_base_flange
    P, cgam, sgam, sign = chain.dh, chain.cos_gamma, chain.sin_gamma, chain.sign
    th, M, cth, sth = s.th, s.M, s.cth, s.sth
    shoulder, elbow, wrist = (cfx >> 2) & 1, (cfx >> 1) & 1, cfx & 1
    c1, sg2, a1, c2 = g.c1, g.sin_gamma_2, g.a1, g.c2
    sg5, c4, elbow_front, r, phi = g.sin_gamma_5, g.c4, g.elbow_front, g.r, g.phi
    # wrist centre: flange origin back along the flange z axis (frame 6 z = axis 6)
    wx = Tb[0, 3] - c4 * Tb[0, 2]
    wy = Tb[1, 3] - c4 * Tb[1, 2]
    wz = Tb[2, 3] - c4 * Tb[2, 2]
    rho = math.sqrt(wx * wx + wy * wy)
    if shoulder == 0:
        th1 = math.atan2(wy, wx)
        x1 = rho
    else:
        th1 = math.atan2(-wy, -wx)
        x1 = -rho
    z1 = wz - c1
    xp = x1 - a1
    yp = sg2 * z1
    r2 = r * r
    c = (xp * xp + yp * yp - c2 * c2 - r2) / (2.0 * c2 * r)
    reachable = True
    if c > 1.0:
        if c > 1.0 + REACH_TOL:
            reachable = False
        c = 1.0
    elif c < -1.0:
        if c < -1.0 - REACH_TOL:
            reachable = False
        c = -1.0
    sn = math.sqrt(max(0.0, 1.0 - c * c))
    if elbow == 1:
        sn = -sn * elbow_front
    else:
        sn = sn * elbow_front
    th3 = math.atan2(sn, c) - phi
    # cos/sin of th1..th3 from the geometry at hand, not by trigonometry (the IK's cost is its
    # transcendental calls: benchmarks/profile_kernel.py): th1 is the direction of the wrist
    # centre, th3 = angle(c, sn) - phi, th2 = angle(xp, yp) - angle(c2 + r c, r sn)
    if 0.0 < rho < math.inf:
        side = 1.0 if shoulder == 0 else -1.0
        cth[0], sth[0] = side * wx / rho, side * wy / rho
    else:
        cth[0], sth[0] = math.cos(th1), math.sin(th1)
    cth[2] = c * g.cos_phi + sn * g.sin_phi
    sth[2] = sn * g.cos_phi - c * g.sin_phi
    bx, by = c2 + r * c, r * sn
    num_c, num_s = xp * bx + yp * by, yp * bx - xp * by
    nn = math.sqrt(num_c * num_c + num_s * num_s)
    if nn > 0.0:
        th2 = math.atan2(num_s, num_c)
        cth[1], sth[1] = num_c / nn, num_s / nn
    else:
        th2 = math.atan2(yp, xp) - math.atan2(by, bx)
        cth[1], sth[1] = math.cos(th2), math.sin(th2)
    th[0], th[1], th[2] = th1, th2, th3
    # orientation of frame 3 from the first three links
    R = _IDENTITY
    for i in range(3):
        R = _rot_link(R, cgam[i], sgam[i], cth[i], sth[i])
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    # M = Rx(gamma_3)^T R_0_3^T R_0_6 = Rz(th4) Ry(beta) Rz(th6), beta = -sin(gamma_4) th5
    cg3, sg3 = cgam[3], sgam[3]
    for j in range(3):
        b0 = R00 * Tb[0, j] + R10 * Tb[1, j] + R20 * Tb[2, j]
        b1 = R01 * Tb[0, j] + R11 * Tb[1, j] + R21 * Tb[2, j]
        b2 = R02 * Tb[0, j] + R12 * Tb[1, j] + R22 * Tb[2, j]
        M[0, j] = b0
        M[1, j] = cg3 * b1 + sg3 * b2
        M[2, j] = -sg3 * b1 + cg3 * b2
    h = math.sqrt(M[0, 2] * M[0, 2] + M[1, 2] * M[1, 2])
    beta = math.atan2(h, M[2, 2])
    # pick the sign of beta that gives the requested sign of q5
    th5 = -sg5 * beta
    q5 = wrap(sign[4] * (th5 - P[4, 3]))
    want_negative = wrist == 1
    if (q5 < 0.0) != want_negative and beta != 0.0:
        beta = -beta
    if h < 1e-12:
        th4 = P[3, 3]  # wrist singular: keep q4 = 0 and give the rotation to joint 6
        c4, s4 = math.cos(th4), math.sin(th4)
    elif beta >= 0.0:
        th4 = math.atan2(M[1, 2], M[0, 2])
        c4, s4 = M[0, 2] / h, M[1, 2] / h
    else:
        th4 = math.atan2(-M[1, 2], -M[0, 2])
        c4, s4 = -M[0, 2] / h, -M[1, 2] / h
    th5 = -sg5 * beta
    hb = math.sqrt(h * h + M[2, 2] * M[2, 2])  # beta = +-atan2(h, M22)
    if hb > 0.0:
        cb, sb = M[2, 2] / hb, (h / hb if beta >= 0.0 else -h / hb)
    else:  # not a rotation (non-finite input): numba raises on a division by zero
        cb, sb = math.cos(beta), math.sin(beta)
    Q00 = c4 * M[0, 0] + s4 * M[1, 0]
    Q10 = -s4 * M[0, 0] + c4 * M[1, 0]
    Q20 = M[2, 0]
    x6 = cb * Q00 - sb * Q20
    th6 = math.atan2(Q10, x6)
    h6 = math.sqrt(x6 * x6 + Q10 * Q10)  # 1 up to rounding: a column of Rz(th6)
    cth[3], sth[3] = c4, s4
    cth[4], sth[4] = cb, -sg5 * sb
    if h6 > 0.0:
        cth[5], sth[5] = x6 / h6, Q10 / h6
    else:  # degenerate input (overflowing positions): numba raises on a division by zero
        cth[5], sth[5] = math.cos(th6), math.sin(th6)
    th[3], th[4], th[5] = th4, th5, th6
    for i in range(6):
        q[i] = wrap(sign[i] * (th[i] - P[i, 3]))
    return reachable


@_inner
def fit_limits(q, limits):
    """Bring q into the limits by whole turns where a joint allows it; True if inside.

    ``limits`` is a :class:`~millpose.robot.kinematics.Limits`; with ``axis3_coupled`` the
    limits of axis 3 apply to ``q3 + q2`` (controller convention of a parallelogram arm).
    """
    lo, hi = limits.lo, limits.hi
    ok = True
    for i in range(6):
        x = q[i]
        off = 0.0
        if limits.axis3_coupled and i == 2:
            off = q[1]
        v = x + off
        if v < lo[i] or v > hi[i]:
            # try one turn either way (joints 4 and 6 usually range beyond +-180 deg)
            if lo[i] <= v + 2.0 * math.pi <= hi[i]:
                q[i] = x + 2.0 * math.pi
            elif lo[i] <= v - 2.0 * math.pi <= hi[i]:
                q[i] = x - 2.0 * math.pi
            else:
                ok = False
    return ok


@_inner
def attached_jacobian(frames, sign, actuated_coupled, p, Jv, Jw):
    """Geometric Jacobian of a point ``p`` (base frame) rigidly attached to the flange.

    Writes base-frame columns ``Jv (3, 6)`` (velocity of p) and ``Jw (3, 6)`` (angular
    velocity) with respect to the serial joint coordinates, or to the actuated axes when
    ``actuated_coupled`` (``q3_actuated = q3 + q2``: column 2 becomes J2 - J3).
    """
    ox, oy, oz = 0.0, 0.0, 0.0
    for i in range(6):
        F = frames[i]
        zx, zy, zz = F[0, 2] * sign[i], F[1, 2] * sign[i], F[2, 2] * sign[i]
        ox, oy, oz = F[0, 3], F[1, 3], F[2, 3]
        rx, ry, rz = p[0] - ox, p[1] - oy, p[2] - oz
        Jv[0, i] = zy * rz - zz * ry
        Jv[1, i] = zz * rx - zx * rz
        Jv[2, i] = zx * ry - zy * rx
        Jw[0, i], Jw[1, i], Jw[2, i] = zx, zy, zz
    if actuated_coupled:
        for k in range(3):
            Jv[k, 1] -= Jv[k, 2]
            Jw[k, 1] -= Jw[k, 2]


@_inner
def rotvec_rel(A, B, C, out):
    """Rotation vector of ``A^T B`` (3x3 blocks of 4x4 poses), expressed in A -> ``out (3,)``.

    ``C (3, 3)`` is scratch."""
    for i in range(3):
        for j in range(3):
            C[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]
    vx = 0.5 * (C[2, 1] - C[1, 2])
    vy = 0.5 * (C[0, 2] - C[2, 0])
    vz = 0.5 * (C[1, 0] - C[0, 1])
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    cth = 0.5 * (C[0, 0] + C[1, 1] + C[2, 2] - 1.0)
    ang = math.atan2(s, cth)
    f = 1.0 if s < 1e-15 else ang / s
    out[0], out[1], out[2] = vx * f, vy * f, vz * f


@njit(cache=_CACHE, inline="always")
def matmul44(A, B, out):
    for i in range(3):
        for j in range(4):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
        out[i, 3] += A[i, 3]
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@njit(cache=_CACHE, inline="always")
def pose_with_alpha(T_base_cl, ca, sa, T_tool_flange, W, out):
    """``out = T_base_cl @ Rz(alpha)^-1 @ T_tool_flange`` (paper eq. 4); ``W (4, 4)`` is scratch."""
    for j in range(4):
        W[0, j] = ca * T_tool_flange[0, j] + sa * T_tool_flange[1, j]
        W[1, j] = -sa * T_tool_flange[0, j] + ca * T_tool_flange[1, j]
        W[2, j] = T_tool_flange[2, j]
        W[3, j] = T_tool_flange[3, j]
    matmul44(T_base_cl, W, out)


@_inner
def ik_scratch():
    """Scratch arrays of :func:`ik_branch`, allocated once per thread or chunk."""
    return IKScratch(np.empty(6), np.empty((3, 3)), np.empty(6), np.empty(6))


@njit(cache=_CACHE, parallel=True)
def fk_batch(chain, q, out):
    """``q (N, 6)`` -> frames ``out (N, 6, 4, 4)``."""
    for b in prange(q.shape[0]):
        fk_frames(chain, q[b], out[b])


@njit(cache=_CACHE)
def fk_batch_serial(chain, q, out):
    """:func:`fk_batch` on one thread: for small batches, where waking the thread pool costs more
    than it saves (and competes with a BLAS pool that is still spinning)."""
    for b in range(q.shape[0]):
        fk_frames(chain, q[b], out[b])


@njit(cache=_CACHE, parallel=True)
def ik_batch(chain, geometry, T_base_flange, q_out, ok_out):
    """All eight branches: ``T_base_flange (N, 4, 4)`` -> ``q_out (N, 8, 6)``, ``ok_out (N, 8)``;
    branch index = cfx = 4 shoulder + 2 elbow + wrist."""
    for b in prange(T_base_flange.shape[0]):
        s = ik_scratch()
        for cfx in range(8):
            ok_out[b, cfx] = ik_branch(chain, geometry, T_base_flange[b], cfx, q_out[b, cfx], s)


@njit(cache=_CACHE)
def ik_batch_serial(chain, geometry, T_base_flange, q_out, ok_out):
    """:func:`ik_batch` on one thread: for small batches (a path check's few thousand poses), where
    waking the thread pool costs more than it saves; it also compiles in half the time."""
    s = ik_scratch()
    for b in range(T_base_flange.shape[0]):
        for cfx in range(8):
            ok_out[b, cfx] = ik_branch(chain, geometry, T_base_flange[b], cfx, q_out[b, cfx], s)
