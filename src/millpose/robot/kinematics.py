"""Forward kinematics, closed-form inverse kinematics and Jacobians, batched over leading axes.

All functions take serial joint coordinates ``q`` [rad] (see :mod:`millpose.robot.model`)
and return lengths in mm. Configuration codes follow ABB's cfx:
``cfx = 4 * shoulder + 2 * elbow + wrist`` with shoulder = wrist centre behind axis 1,
elbow = wrist centre behind the lower arm, wrist = axis 5 negative.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from millpose.robot import kernels as K
from millpose.robot.model import RobotModel
from millpose.transforms import check_transform

__all__ = [
    "CONFIG_NAMES",
    "config_name",
    "OPWGeometry",
    "Chain",
    "Limits",
    "opw_geometry",
    "chain",
    "kernel_limits",
    "fk",
    "fk_frames",
    "ik",
    "ik_config",
    "jacobian",
    "REFERENCE_FRAMES",
    "JOINT_COORDINATES",
    "within_limits",
    "configuration_of",
]

CONFIG_NAMES = {
    0: "front/front/q5+", 1: "front/front/q5-", 2: "front/behind/q5+", 3: "front/behind/q5-",
    4: "behind/front/q5+", 5: "behind/front/q5-", 6: "behind/behind/q5+", 7: "behind/behind/q5-",
}


def config_name(cfx: int) -> str:
    """Human-readable label of a cfx code: shoulder / elbow / sign of axis 5."""
    if cfx not in CONFIG_NAMES:
        raise ValueError(f"configuration must be an integer 0..7 (ABB cfx), got {cfx!r}")
    return CONFIG_NAMES[cfx]


def _q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 6:
        raise ValueError(f"Expected `q` to have shape (..., 6), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("`q` contains NaN or infinite values")
    return q


SERIAL_BELOW_POSES = 20_000  # FK of fewer poses runs on one thread (0.1 us each)
# IK (all eight branches) of fewer poses runs on one thread: measured on the shared 2-core machine,
# 911 poses (the paper path check) 2.0 against 12 ms, 5,000 15 against 24 ms, 20,000 66 against 62 ms
SERIAL_BELOW_IK_POSES = 5_000


class OPWGeometry(NamedTuple):
    """Constants of the closed-form IK of an ortho-parallel arm with a spherical wrist.

    The lengths are OPW's parameters (Brandstoetter, Angerer & Hofbaur, "An analytical
    solution of the inverse kinematics problem of industrial serial manipulators with an
    ortho-parallel basis and a spherical wrist", 2014), with OPW's signs, so that they can be
    handed to an OPW solver (``tests/test_oracles.py`` checks them against py-opw-kinematics);
    the structure check of :class:`~millpose.robot.model.RobotModel` guarantees ``b = 0``.
    The remaining fields are millpose's: how the MDH frames sit on that geometry.
    """

    c1: float  # axis 2 above the base frame (d of joint 1) [mm]
    a1: float  # shoulder offset: axis 2 from axis 1 (a_prev of joint 2) [mm]
    c2: float  # lower arm: axis 2 to axis 3 (a_prev of joint 3) [mm]
    a2: float  # elbow offset: wrist centre from axis 3 along -x_3 (-a_prev of joint 4) [mm]
    c3: float  # upper arm: wrist centre from axis 3 along y_3 (-sin(gamma_prev_4) d_4) [mm]
    c4: float  # wrist centre to flange (d of joint 6) [mm]
    sin_gamma_2: float  # +-1: sense of axis 2 (twist gamma_prev of joint 2)
    sin_gamma_5: float  # +-1: sense of axis 5 (twist gamma_prev of joint 5)
    elbow_front: float  # sign of sin(theta_3 + phi) at the home posture
    r: float  # axis 3 to wrist centre, hypot(a2, c3) [mm]
    phi: float  # angle of the wrist centre about axis 3 from x_3, atan2(c3, -a2) [rad]
    cos_phi: float  # cos(phi), sin(phi): the IK turns the elbow angle without trigonometry
    sin_phi: float


class Chain(NamedTuple):
    """One kinematic chain as the compiled kernels read it (built once per model).

    The kernels' named inputs are flat tuples: numba's parallel loops do not accept a tuple
    nested in a tuple, so the OPW geometry travels beside the chain, not inside it.
    """

    dh: np.ndarray  # (6, 4) rows [gamma_prev, a_prev, d, theta_offset] [rad, mm, mm, rad]
    cos_gamma: np.ndarray  # (6,)
    sin_gamma: np.ndarray  # (6,)
    sign: np.ndarray  # (6,) joint signs


class Limits(NamedTuple):
    """Joint limits as the compiled kernels read them."""

    lo: np.ndarray  # (6,) [rad]
    hi: np.ndarray  # (6,) [rad]
    axis3_coupled: bool  # the limits of axis 3 apply to q3 + q2 (controller convention)


def opw_geometry(model: RobotModel) -> OPWGeometry:
    """The IK constants of the nominal DH table."""
    P = model.dh
    g3, a3, d4 = P[3, 0], P[3, 1], P[3, 2]
    x3, y3 = a3, -math.sin(g3) * d4  # wrist centre in frame 3
    phi = math.atan2(y3, x3)
    elbow_front = 1.0 if math.sin(P[2, 3] + phi) >= 0 else -1.0
    return OPWGeometry(c1=float(P[0, 2]), a1=float(P[1, 1]), c2=float(P[2, 1]), a2=float(-x3),
                       c3=float(y3), c4=float(P[5, 2]), sin_gamma_2=math.sin(P[1, 0]),
                       sin_gamma_5=math.sin(P[4, 0]), elbow_front=elbow_front,
                       r=math.hypot(x3, y3), phi=phi, cos_phi=math.cos(phi), sin_phi=math.sin(phi))


def chain(model: RobotModel, *, actual: bool = False) -> Chain:
    """The nominal chain, or with ``actual`` the chain with the joint-parameter errors added."""
    # fresh, writeable copies: a read-only array would be a second numba type (and a second
    # compilation of every kernel that takes a Chain, measured on a cold cache)
    P = np.array(model.dh + model.dh_error if actual else model.dh, dtype=float)
    return Chain(P, np.cos(P[:, 0]), np.sin(P[:, 0]), np.array(model.joint_sign, dtype=float))


def kernel_limits(model: RobotModel) -> Limits:
    axis3 = model.limits_convention == "controller" and model.coupling == "parallelogram_23"
    return Limits(np.ascontiguousarray(model.limits_rad[:, 0]),
                  np.ascontiguousarray(model.limits_rad[:, 1]), axis3)


def fk_frames(model: RobotModel, q: np.ndarray, *, actual: bool = False) -> np.ndarray:
    """Poses ``T_base_i`` of frames 1..6, shape ``(..., 6, 4, 4)``.

    ``actual=True`` uses the DH table with the joint-parameter errors added.
    """
    q = _q(q)
    flat = np.ascontiguousarray(q.reshape(-1, 6))
    out = np.empty((flat.shape[0], 6, 4, 4))
    batch = K.fk_batch if flat.shape[0] > SERIAL_BELOW_POSES else K.fk_batch_serial
    batch(chain(model, actual=actual), flat, out)
    return out.reshape(q.shape[:-1] + (6, 4, 4))


def fk(model: RobotModel, q: np.ndarray, *, actual: bool = False) -> np.ndarray:
    """Flange pose ``T_base_flange``, shape ``(..., 4, 4)``."""
    return fk_frames(model, q, actual=actual)[..., 5, :, :]


def ik(model: RobotModel, T_base_flange: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All eight closed-form branches.

    Returns
    -------
    q : ndarray, shape (..., 8, 6)
        Serial joint coordinates [rad] in (-pi, pi]; index 1 of the branch axis is cfx.
    reachable : ndarray of bool, shape (..., 8)
        False where the pose is out of reach for that branch (q then holds the
        closest stretched solution).
    """
    T = check_transform(T_base_flange, "T_base_flange")
    flat = np.ascontiguousarray(T.reshape(-1, 4, 4))
    q = np.empty((flat.shape[0], 8, 6))
    ok = np.empty((flat.shape[0], 8), dtype=np.bool_)
    batch = K.ik_batch if flat.shape[0] > SERIAL_BELOW_IK_POSES else K.ik_batch_serial
    batch(chain(model), opw_geometry(model), flat, q, ok)
    return q.reshape(T.shape[:-2] + (8, 6)), ok.reshape(T.shape[:-2] + (8,))


def ik_config(model: RobotModel, T_base_flange: np.ndarray, cfx: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """The branch of configuration ``cfx``: ``q (..., 6)``, ``reachable (...)``."""
    config_name(cfx)
    q, ok = ik(model, T_base_flange)
    return q[..., cfx, :], ok[..., cfx]


REFERENCE_FRAMES = ("local", "base", "local_base_aligned")
JOINT_COORDINATES = ("serial", "actuated")


def jacobian(model: RobotModel, q: np.ndarray, T_flange_frame: np.ndarray | None = None, *,
             reference: str = "local", coordinates: str = "serial") -> np.ndarray:
    """Geometric Jacobian of a frame rigidly attached to the flange (pinocchio's ReferenceFrame).

    Parameters
    ----------
    q : array_like, shape (..., 6)
        Serial joint coordinates [rad].
    T_flange_frame : array_like, shape (4, 4) or (..., 4, 4), optional
        Pose of the frame in the flange frame [mm]; the flange itself by default.
    reference : {"local", "base", "local_base_aligned"}
        Where the twist is taken and in which axes it is expressed, as pinocchio's
        ``LOCAL``, ``WORLD`` and ``LOCAL_WORLD_ALIGNED`` with the base frame as the world:

        * ``local``: velocity of the frame's origin and angular velocity, in the frame's axes;
        * ``base``: the spatial twist, velocity of the point that coincides with the base
          origin, in base axes;
        * ``local_base_aligned``: velocity of the frame's origin, in base axes.
    coordinates : {"serial", "actuated"}
        Differentiate with respect to the serial joint coordinates ``q`` or to the actuated
        (controller) axes ``C q``; they differ only for a parallelogram arm (axis 3 of the
        controller is ``q3 + q2``).

    Returns
    -------
    J : ndarray, shape (..., 6, 6)
        Rows ``[v; w]`` [mm/rad; rad/rad], one column per joint coordinate.
    """
    if reference not in REFERENCE_FRAMES:
        raise ValueError(f"`reference` must be one of {REFERENCE_FRAMES}, got {reference!r}")
    if coordinates not in JOINT_COORDINATES:
        raise ValueError(f"`coordinates` must be one of {JOINT_COORDINATES}, got {coordinates!r}")
    q = _q(q)
    frames = fk_frames(model, q)
    if T_flange_frame is None:
        T_flange_frame = np.eye(4)
    T_flange_frame = check_transform(T_flange_frame, "T_flange_frame")
    T_base_frame = frames[..., 5, :, :] @ T_flange_frame
    # the point whose velocity the rows give: the frame's origin, or the base origin
    p = (np.zeros(T_base_frame.shape[:-2] + (1, 3)) if reference == "base"
         else T_base_frame[..., None, :3, 3])
    z = frames[..., :3, 2] * model.joint_sign[:, None]
    o = frames[..., :3, 3]
    Jv = np.cross(z, p - o)  # (..., 6 joints, 3)
    J = np.swapaxes(np.concatenate([Jv, z], axis=-1), -1, -2)  # (..., 6, 6 joints), base axes
    if reference == "local":
        Rt = np.swapaxes(T_base_frame[..., :3, :3], -1, -2)
        J = np.concatenate([Rt @ J[..., :3, :], Rt @ J[..., 3:, :]], axis=-2)
    if coordinates == "actuated":
        J = J @ np.linalg.inv(model.coupling_matrix)
    return J


def within_limits(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """True where serial joints ``q (..., 6)`` satisfy the limits (in their convention)."""
    q = _q(q)
    v = q @ model.limits_serial_matrix().T
    return np.all((v >= model.limits_rad[:, 0]) & (v <= model.limits_rad[:, 1]), axis=-1)


def configuration_of(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """The cfx code ``(...)`` of joint solutions ``q (..., 6)``, from the geometry."""
    q = _q(q)
    frames = fk_frames(model, q)
    g = opw_geometry(model)
    wc = frames[..., 5, :3, 3] - g.c4 * frames[..., 5, :3, 2]
    f1 = frames[..., 0, :, :]
    rel = wc - f1[..., :3, 3]
    x1 = np.einsum("...i,...i->...", rel, f1[..., :3, 0])
    shoulder = (x1 < 0).astype(int)
    f2 = frames[..., 1, :, :]
    rel2 = wc - f2[..., :3, 3]
    y2 = np.einsum("...i,...i->...", rel2, f2[..., :3, 1])
    elbow = ((y2 * g.elbow_front) < 0).astype(int)
    wrist = (q[..., 4] < 0).astype(int)
    return 4 * shoulder + 2 * elbow + wrist
