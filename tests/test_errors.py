"""The two error terms against physical cross-checks done with plain forward kinematics."""

import numpy as np
import pytest

from millpose.config import load_preset
from millpose.errormodel import STATUS_NAMES, evaluate, evaluate_summary
from millpose.exceptions import InputError
from millpose.robot import fk, fk_frames, ik_config, jacobian
from millpose.transforms import inv, rot_z


@pytest.fixture(scope="module")
def paper():
    return load_preset("paper")[0]


def _cl_pose(job, alpha, rail, i):
    """T_base_cl and the commanded joints of point i, computed without the kernel."""
    T_base_cl = job.cell.T_base_work(rail) @ job.path.T_work_cl[i]
    T_flange_cl = job.tool.T_flange_tool @ rot_z(alpha)
    T_base_flange = T_base_cl @ inv(T_flange_cl)  # paper eq. 4
    q, ok = ik_config(job.robot, T_base_flange, job.configuration)
    assert ok
    return T_base_cl, T_flange_cl, q


@pytest.mark.parametrize("alpha_deg, rail", [(98.4, -30.4), (10.0, -600.0), (250.0, 300.0)])
def test_a_k_equals_deflected_forward_kinematics(paper, alpha_deg, rail):
    """tau = J^T w, dq = K^-1 tau on the actuated axes, FK of the deflected joints."""
    alpha = np.deg2rad(alpha_deg)
    ev = evaluate(paper, alpha, rail)
    robot = paper.robot
    for i in (0, 20, 40, 61):
        T_base_cl, T_flange_cl, q = _cl_pose(paper, alpha, rail, i)
        J_cl = jacobian(robot, q, T_flange_cl, coordinates="actuated")
        tau = J_cl.T @ paper.wrench_cl[i]
        dq_serial = robot.to_serial(tau / robot.stiffness_Nmm_per_rad)
        s = 1e-4  # first order: scale the deflection down, then back up
        T_def = fk(robot, q + s * dq_serial) @ T_flange_cl
        d_cl = T_base_cl[:3, :3].T @ (T_def[:3, 3] - T_base_cl[:3, 3]) / s
        assert ev.a_k_mm[i] == pytest.approx(d_cl[0], rel=1e-4)
        assert ev.a_k_mm[i] > 0  # a force along +x_cl pushes the tool along +x_cl


def test_per_point_wrenches_with_moments_deflect_as_forward_kinematics(paper, rng):
    """A different wrench [f; m] at every point, moments included: the kernel's a_k equals the
    x_cl displacement of FK at the joints deflected by K^-1 J^T w (first order)."""
    n = paper.path.n
    wrench = np.column_stack([rng.uniform(-600, 600, (n, 3)), rng.uniform(-8e4, 8e4, (n, 3))])
    job = paper.replace(wrench_cl=wrench)
    alpha, rail = np.deg2rad(40.0), -400.0
    ev = evaluate(job, alpha, rail)
    robot = job.robot
    for i in (3, 17, 33, 58):
        T_base_cl, T_flange_cl, q = _cl_pose(job, alpha, rail, i)
        tau = jacobian(robot, q, T_flange_cl, coordinates="actuated").T @ wrench[i]
        dq = robot.to_serial(tau / robot.stiffness_Nmm_per_rad)
        s = 1e-4
        T_def = fk(robot, q + s * dq) @ T_flange_cl
        d_cl = T_base_cl[:3, :3].T @ (T_def[:3, 3] - T_base_cl[:3, 3]) / s
        assert ev.a_k_mm[i] == pytest.approx(d_cl[0], rel=1e-4, abs=1e-9)
    # moments alone deflect the tool too (the paper neglects them; the kernel does not)
    moments = paper.replace(wrench_cl=np.column_stack([np.zeros((n, 3)), wrench[:, 3:]]))
    assert np.abs(evaluate(moments, alpha, rail).a_k_mm).max() > 1e-3


def test_joint_limit_bit_agrees_with_within_limits(paper, rng):
    """The kernel's JOINT_LIMIT bit is set exactly when no whole-turn shift (-1, 0, +1 turn of
    each joint) of the IK solution satisfies :func:`within_limits`, for limits narrow enough
    to bind on every axis and an axis 6 wide enough to need a shift."""
    import dataclasses
    import itertools

    from millpose.errormodel import Status
    from millpose.robot import within_limits

    lim = np.deg2rad([[-60, 60], [-40, 80], [-20, 100], [-150, 150], [-100, 100], [-400, 400]])
    job = paper.replace(robot=dataclasses.replace(paper.robot, limits_rad=lim))
    alpha = rng.uniform(0, 2 * np.pi, (40, 1))
    rail = rng.uniform(-900, 400, (40,))
    ev = evaluate(job, alpha, rail)
    ok = (ev.status & Status.UNREACHABLE) == 0
    q = ev.q[ok]
    shifts = 2 * np.pi * np.array(list(itertools.product((-1, 0, 1), repeat=6)))  # (729, 6)
    inside = within_limits(job.robot, q[:, None, :] + shifts[None]).any(axis=1)
    flagged = (ev.status[ok] & Status.JOINT_LIMIT) != 0
    np.testing.assert_array_equal(flagged, ~inside)
    assert flagged.any() and (~flagged).any()
    # where the bit is clear, the joints the kernel returns are inside as they stand
    assert within_limits(job.robot, q[~flagged]).all()


@pytest.mark.parametrize("scale", [1e-2, 1e-3])
def test_a_q_paper_mode_matches_perturbed_forward_kinematics(paper, scale):
    """Relative displacement CL point - workpiece origin, from FK of the perturbed model."""
    job = paper.replace(robot=paper.robot.with_errors(paper.robot.dh_error * scale))
    alpha, rail = np.deg2rad(98.4), -30.4
    ev = evaluate(job, alpha, rail)
    T_base_work = job.cell.T_base_work(rail)
    for i in (0, 17, 33, 50):
        T_base_cl, T_flange_cl, q = _cl_pose(job, alpha, rail, i)
        T_nom, T_act = fk(job.robot, q), fk(job.robot, q, actual=True)
        r_cl = np.append(T_flange_cl[:3, 3], 1.0)
        r_w = inv(T_nom) @ T_base_work[:, 3]  # workpiece origin, fixed to the flange
        disp = (T_act - T_nom) @ r_cl - (T_act - T_nom) @ r_w
        expected = T_base_cl[:3, 0] @ disp[:3]
        # first-order model: agreement to second order in the error size
        assert ev.a_q_mm[i] == pytest.approx(expected, abs=50 * scale**2 + 1e-12)


def test_a_q_touch_off_and_none_modes_are_exact(paper):
    alpha, rail = np.deg2rad(40.0), -200.0
    T_base_work = paper.cell.T_base_work(rail)
    # touch-off posture: the tool stands on the work frame as on a CL frame (eq. 4)
    T0 = T_base_work @ inv(paper.tool.T_flange_tool @ rot_z(alpha))
    q0, ok0 = ik_config(paper.robot, T0, paper.configuration)
    assert ok0
    r = np.append(paper.tool.T_flange_tool[:3, 3], 1.0)
    e0 = (fk(paper.robot, q0, actual=True) - fk(paper.robot, q0)) @ r
    ev_t = evaluate(paper.replace(a_q_reference="touch_off"), alpha, rail)
    ev_n = evaluate(paper.replace(a_q_reference="none"), alpha, rail)
    for i in (3, 30, 60):
        T_base_cl, _, q = _cl_pose(paper, alpha, rail, i)
        ei = (fk(paper.robot, q, actual=True) - fk(paper.robot, q)) @ r
        x = T_base_cl[:3, 0]
        assert ev_n.a_q_mm[i] == pytest.approx(x @ ei[:3], abs=1e-9)
        assert ev_t.a_q_mm[i] == pytest.approx(x @ (ei - e0)[:3], abs=1e-9)


def test_touch_off_posture_kept_along_a_row_equals_solved_at_every_point(paper):
    """The kernel keeps the touch-off posture (a function of alpha and L only) for the next
    points of a candidate row with the same alpha: rows of one alpha give, bit for bit, what
    rows whose alpha changes at every point (the posture solved anew each time) give."""
    job = paper.replace(a_q_reference="touch_off")
    n = job.path.n
    alpha = np.deg2rad(np.arange(0.0, 360.0, 15.0))  # 24 candidates
    shift = (np.arange(alpha.size)[:, None] + np.arange(n)[None, :]) % alpha.size  # (24, n)
    statuses = []
    for rail in (-1500.0, -30.4, 900.0):
        rows = evaluate(job, alpha[:, None], rail, vectors=True)  # one alpha per row
        mixed = evaluate(job, alpha[shift], rail, vectors=True)  # a new alpha at every point
        statuses.append(rows.status)
        k = shift  # point i of mixed row b is candidate shift[b, i] of rows
        i = np.arange(n)[None, :]
        np.testing.assert_array_equal(mixed.status, rows.status[k, i])
        np.testing.assert_array_equal(mixed.a_q_mm, rows.a_q_mm[k, i])
        np.testing.assert_array_equal(mixed.error_q_mm, rows.error_q_mm[k, i])
    status = np.concatenate(statuses)
    assert np.any(status != 0) and np.any(status == 0)
    # the same alpha on consecutive rows at two rail values: the posture is solved again
    both = evaluate(job, np.repeat(alpha, 2)[:, None], np.tile([-1500.0, 900.0], alpha.size))
    for j, rail in enumerate((-1500.0, 900.0)):
        one = evaluate(job, alpha[:, None], rail)
        np.testing.assert_array_equal(both.status[j::2], one.status)
        np.testing.assert_array_equal(both.a_q_mm[j::2], one.a_q_mm)


def test_zero_errors_give_zero_a_q(paper):
    job = paper.replace(robot=paper.robot.with_errors(np.zeros((6, 4))))
    for mode in ("paper", "touch_off", "none"):
        ev = evaluate(job.replace(a_q_reference=mode), np.deg2rad(98.4), -30.4)
        assert np.abs(ev.a_q_mm).max() < 1e-9


def test_joints_reproduce_the_cl_frames(paper):
    alpha = np.deg2rad(np.linspace(0, 300, paper.path.n))
    ev = evaluate(paper, alpha, 50.0)
    T = fk(paper.robot, ev.q) @ paper.tool.T_flange_tool @ rot_z(alpha)
    T_ref = paper.cell.T_base_work(50.0) @ paper.path.T_work_cl
    ok = ev.status & STATUS_NAMES["unreachable"] == 0
    np.testing.assert_allclose(T[ok], T_ref[ok], atol=1e-8)


def test_batched_equals_stacked_and_summary_matches(paper, rng):
    alpha = rng.uniform(0, 2 * np.pi, (3, 4, paper.path.n))
    rail = rng.uniform(-900, 400, (3, 4))
    ev = evaluate(paper, alpha, rail)
    for idx in np.ndindex(3, 4):
        one = evaluate(paper, alpha[idx], rail[idx])
        np.testing.assert_array_equal(one.a_k_mm, ev.a_k_mm[idx])
        np.testing.assert_array_equal(one.status, ev.status[idx])
    s = evaluate_summary(paper, alpha, rail, chunk_postures=100)  # forces several chunks
    np.testing.assert_allclose(s["objective_mm"], ev.objective_mm, rtol=1e-12)
    np.testing.assert_array_equal(s["n_infeasible"], np.count_nonzero(ev.status, axis=-1))
    for name, bit in STATUS_NAMES.items():
        np.testing.assert_array_equal(s[f"n_{name}"], np.count_nonzero(ev.status & bit, axis=-1))


def test_feasibility_flags(paper):
    ev = evaluate(paper, 0.0, 1000.0)  # outside the rail range [-900, 400]
    assert np.all(ev.status & STATUS_NAMES["rail_range"])
    far = paper.replace(cell=paper.cell.__class__(
        T_global_work=paper.cell.T_global_work @ np.diag([1.0, 1, 1, 1]) + np.array(
            [[0, 0, 0, 0], [0, 0, 0, 3000.0], [0, 0, 0, 0], [0, 0, 0, 0]]),
        rail_range_mm=[-900, 400]))
    assert np.all(evaluate(far, 0.0, 0.0).status & STATUS_NAMES["unreachable"])
    strict = paper.replace(min_abs_q5_rad=np.deg2rad(89.0))
    assert np.any(evaluate(strict, 1.0, 0.0).status & STATUS_NAMES["wrist_singularity"])


def test_input_errors(paper):
    with pytest.raises(ValueError, match=r"Expected `alpha` to broadcast to \(\.\.\., 62\)"):
        evaluate(paper, np.zeros(5), 0.0)
    with pytest.raises(InputError, match="must be finite numbers"):
        evaluate(paper, np.nan, 0.0)
    with pytest.raises(InputError, match="has no joint stiffness"):
        evaluate(paper.replace(robot=paper.robot.with_stiffness(None)), 0.0, 0.0)
    with pytest.raises(ValueError, match="`a_q_reference` must be one of"):
        paper.replace(a_q_reference="tool")
    with pytest.raises(ValueError, match=r"Expected `wrench_cl_N_Nm` to have shape \(6,\) or \(62, 6\)"):
        paper.replace(wrench_cl=[1, 2, 3])
    with pytest.raises(ValueError, match="`wrench_cl_N_Nm` must hold finite numbers"):
        paper.replace(wrench_cl=[1, 2, np.inf, 0, 0, 0])
    with pytest.raises(ValueError, match=r"`min_abs_q5_deg` must be in \[0, 90\) deg"):
        paper.replace(min_abs_q5_rad=2.0)
    with pytest.raises(ValueError, match="a new path of another length needs its own"):
        paper.replace(wrench_cl=np.arange(62 * 6.0).reshape(62, 6)).replace(
            path=paper.path.__class__(paper.path.T_work_cl[:3], paper.path.group[:3],
                                      paper.path.group_names))


def test_a_q_paper_mode_equals_the_equations_written_out(paper):
    """Eqs. 6-8 literally: E_D_E from the two models, Ad_v to the CL frame and to the
    workpiece frame, the workpiece displacement turned into CL axes, x component."""
    from millpose.transforms import adjoint, rotvec_between

    alpha, rail = np.deg2rad(98.4), -30.4
    ev = evaluate(paper, alpha, rail)
    T_base_work = paper.cell.T_base_work(rail)
    for i in (1, 25, 47):
        T_base_cl, T_flange_cl, q = _cl_pose(paper, alpha, rail, i)
        T_nom, T_act = fk(paper.robot, q), fk(paper.robot, q, actual=True)
        D_E = np.concatenate([T_nom[:3, :3].T @ (T_act[:3, 3] - T_nom[:3, 3]),  # eq. 6
                              rotvec_between(T_nom[:3, :3], T_act[:3, :3])])
        D_cl = adjoint(inv(T_flange_cl)) @ D_E  # eq. 7, in the CL frame
        T_work_flange = inv(T_base_work) @ T_nom
        D_w = adjoint(T_work_flange) @ D_E  # the workpiece origin, in the work frame
        R_cl_work = T_base_cl[:3, :3].T @ T_base_work[:3, :3]
        assert ev.a_q_mm[i] == pytest.approx(D_cl[0] - (R_cl_work @ D_w[:3])[0], abs=1e-9)  # eq. 8


def test_work_plane_clearance_is_the_arms_distance_to_the_part(paper):
    """The flag agrees with the signed distances of the frame origins from the plane."""
    alpha, rail = np.deg2rad(98.4), -30.4
    T_base_work = paper.cell.T_base_work(rail)
    n, o = T_base_work[:3, 2], T_base_work[:3, 3]  # z_work points into the part
    ev0 = evaluate(paper.replace(work_plane_clearance_mm=None), alpha, rail)
    origins = fk_frames(paper.robot, ev0.q)[..., :3, 3][:, [1, 2, 3, 5]]  # (n, 4, 3)
    d = np.einsum("pkj,j->pk", origins - o, n)
    closest = -d.max(axis=1)  # distance of the arm's nearest checked point, per CL point
    assert closest.min() > 50.0  # the preset's arm keeps the default clearance
    # clearances between the distances, away from ties (many points share the shoulder's)
    levels = np.unique(np.round(closest, 6))
    between = (levels[:-1] + levels[1:]) / 2
    for clearance in (0.0, *between[:: max(1, len(between) // 4)], closest.max() + 1.0):
        ev = evaluate(paper.replace(work_plane_clearance_mm=clearance), alpha, rail)
        flagged = (ev.status & STATUS_NAMES["work_plane"]) != 0
        np.testing.assert_array_equal(flagged, closest < clearance)
    with pytest.raises(ValueError, match=r"`work_plane_clearance_mm` must be >= 0 mm \(or None: off\)"):
        paper.replace(work_plane_clearance_mm=-5.0)


@pytest.mark.parametrize("mode", ["touch_off", "none"])
def test_error_vectors_are_the_full_displacements(paper, rng, mode):
    """e_q is the exact TCP position error (actual minus nominal model, minus the touch-off
    posture's in touch_off mode) and e_k the first-order deflection of FK under K^-1 J^T w, both
    in the CL axes; a_q and a_k are their x components."""
    n = paper.path.n
    wrench = np.column_stack([rng.uniform(-600, 600, (n, 3)), rng.uniform(-5e4, 5e4, (n, 3))])
    job = paper.replace(a_q_reference=mode, wrench_cl=wrench)
    alpha, rail = np.deg2rad(40.0), -400.0
    ev = evaluate(job, alpha, rail, vectors=True)
    np.testing.assert_array_equal(ev.a_q_mm, ev.error_q_mm[:, 0])
    np.testing.assert_array_equal(ev.a_k_mm, ev.error_k_mm[:, 0])
    robot = job.robot
    T_base_work = job.cell.T_base_work(rail)
    for i in (0, 22, 50):
        T_base_cl, T_flange_cl, q = _cl_pose(job, alpha, rail, i)
        R = T_base_cl[:3, :3]
        tcp = job.tool.T_flange_tool[:, 3]
        e = (fk(robot, q, actual=True) - fk(robot, q)) @ tcp
        if mode == "touch_off":
            T0 = T_base_work @ inv(T_flange_cl)
            q0, ok = ik_config(robot, T0, job.configuration)
            assert ok
            e = e - (fk(robot, q0, actual=True) - fk(robot, q0)) @ tcp
        np.testing.assert_allclose(ev.error_q_mm[i], R.T @ e[:3], atol=1e-9)
        tau = jacobian(robot, q, T_flange_cl, coordinates="actuated").T @ wrench[i]
        dq = robot.to_serial(tau / robot.stiffness_Nmm_per_rad)
        s = 1e-4
        d = (fk(robot, q + s * dq) @ T_flange_cl)[:3, 3] - T_base_cl[:3, 3]
        np.testing.assert_allclose(ev.error_k_mm[i], R.T @ d / s, rtol=1e-4, atol=1e-6)


def test_error_measures_are_what_they_say(paper):
    """Each measure, computed by the kernel, equals its definition on the kernel's vectors, and the
    summary's objective is its mean; eq. 5 stays the default."""
    from millpose.errormodel import error_measure

    alpha = np.deg2rad(np.array([[10.0], [100.0], [250.0]]))
    rail = np.array([-600.0, 0.0, 200.0])
    by_name = {}
    for name in ("paper", "depth", "in_plane", "norm"):
        job = paper.replace(error_measure=name)
        ev = evaluate(job, alpha, rail, vectors=True)
        e_q, e_k = ev.error_q_mm, ev.error_k_mm
        total = e_q + e_k
        expected = {"paper": np.abs(e_q[..., 0]) + np.abs(e_k[..., 0]), "depth": np.abs(total[..., 0]),
                    "in_plane": np.hypot(total[..., 0], total[..., 1]),
                    "norm": np.sqrt((total ** 2).sum(-1))}[name]
        np.testing.assert_allclose(ev.error_mm, expected, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(error_measure(name, e_q, e_k), expected, rtol=1e-12)
        s = evaluate_summary(job, alpha, rail)
        np.testing.assert_allclose(s["objective_mm"], expected.mean(axis=-1), rtol=1e-12)
        by_name[name] = ev.objective_mm
    np.testing.assert_allclose(by_name["paper"], evaluate(paper, alpha, rail).mean_abs_a_q_mm
                               + evaluate(paper, alpha, rail).mean_abs_a_k_mm, rtol=1e-12)
    assert np.all(by_name["depth"] <= by_name["paper"] + 1e-12)  # |a + b| <= |a| + |b|
    assert np.all(by_name["in_plane"] <= by_name["norm"] + 1e-12)
    with pytest.raises(ValueError, match=r"`error_measure` must be one of \('paper', 'depth'"):
        paper.replace(error_measure="max")


def test_paper_reference_is_blind_to_length_errors_and_touch_off_is_not(paper):
    """Eqs. 6-8 taken literally cancel the flange translation error: with only the 12 length
    errors (d_a, d_d) a_q is zero at every point in `paper` mode, but not in `touch_off`, the
    default of user jobs."""
    from millpose.job import DEFAULT_A_Q_REFERENCE

    lengths = paper.robot.with_errors(paper.robot.dh_error * np.array([0.0, 1.0, 1.0, 0.0]))
    alpha, rail = np.deg2rad(359.27), -752.89
    ev = evaluate(paper.replace(robot=lengths), alpha, rail, vectors=True)
    assert np.abs(ev.error_q_mm).max() < 1e-12
    touch = evaluate(paper.replace(robot=lengths, a_q_reference="touch_off"), alpha, rail)
    assert float(touch.mean_abs_a_q_mm) == pytest.approx(0.375, abs=5e-4)  # README, benchmarks/a_q_modes.py
    assert DEFAULT_A_Q_REFERENCE == "touch_off"
