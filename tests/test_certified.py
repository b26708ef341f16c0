"""The certified coarse-to-fine search equals the exhaustive table, for every structure.

Oracles: the exhaustive solver (every point at every node of the same final grid) on the paper
job and on a held-out-like job (a curved 300-point path on a tilted plane, the rail along y,
a fifth of the map feasible); the a-posteriori check of the curvature assumption over the whole
exhaustive table; the wrist-sweep fallback against the raw table cell it starts from.
"""

import dataclasses

import numpy as np
import pytest

from curvedjob import write_job
from millpose.config import load_job, load_preset
from millpose.errormodel import evaluate
from millpose.optimize import certified as C
from millpose.optimize.exact import _Reducer, _Stats
from millpose.optimize.problem import PostureProblem, wrapped_step
from millpose.optimize.solve import Settings, optimize
from millpose.pathcheck import wrist_sweeps
from millpose.robot.kinematics import opw_geometry

CASES = [("shared", None), ("edge", None), ("point", None), ("point", 5.0)]


@pytest.fixture(scope="module")
def paper():
    return load_preset("paper")


@pytest.fixture(scope="module")
def curved(tmp_path_factory):
    return load_job(write_job(tmp_path_factory.mktemp("curved"), 300))


@pytest.fixture(scope="module")
def paper_table(paper):
    job, search = paper
    a, r = _grid(PostureProblem(job, "shared", search), 2.0, 10.0)
    return a, r, _table(job, a, r)


@pytest.fixture(scope="module")
def curved_table(curved):
    job, search = curved
    a, r = _grid(PostureProblem(job, "shared", search), 6.0, 20.0)
    return a, r, _table(job, a, r)


def _grid(problem, da_deg, dl_mm):
    a = np.deg2rad(np.arange(0.0, 360.0, da_deg))
    r = np.arange(problem.rail_bounds_mm[0], problem.rail_bounds_mm[1] + 1e-9, dl_mm)
    return a, r


def _table(job, a, r):
    """The exhaustive table ``(nA, nL, n)`` in float64, inf where infeasible (as solve_grid
    streams it), once per job for every structure."""
    ev = evaluate(job, a[:, None, None], r[None, :], joints=False)
    return np.where(ev.status != 0, np.inf, ev.error_mm)


def _same(problem, a, r, E, strides=C.COARSE_STRIDES):
    """The certified answer is the exhaustive one: objective to 1e-9 mm, same cell."""
    reducer = _Reducer(problem, a, r.size)
    reducer.add(0, E)
    obj, alpha_g, l = reducer.result()
    c_obj, c_alpha, c_l, _, _, search = C.certified_grid(problem, a, r, strides=strides)
    assert c_obj == pytest.approx(obj, abs=1e-9)
    assert c_l == l
    np.testing.assert_allclose(c_alpha, alpha_g, atol=1e-12)
    info = search.info
    assert info.evaluations_exhaustive == a.size * r.size * problem.job.path.n
    return info


@pytest.mark.parametrize("grouping, bound_deg", CASES)
def test_paper_job_certified_equals_exhaustive(paper, paper_table, grouping, bound_deg):
    job, search = paper
    problem = PostureProblem(job, grouping, search, None if bound_deg is None else np.deg2rad(bound_deg))
    info = _same(problem, *paper_table)
    assert info.evaluations < 0.9 * info.evaluations_exhaustive  # it saves evaluations


@pytest.mark.parametrize("grouping, bound_deg", CASES)
def test_curved_job_certified_equals_exhaustive(curved, curved_table, grouping, bound_deg):
    job, search = curved
    assert job.path.n == 300 and np.allclose(job.cell.rail_axis, [0.0, 1.0, 0.0])
    problem = PostureProblem(job, grouping, search, None if bound_deg is None else np.deg2rad(bound_deg))
    info = _same(problem, *curved_table, strides=(2, 4))
    # a third of this job's map lies near the reach edge, where nothing is bounded: the coarse
    # nodes may then cost more than they save (the paper job's test asserts the saving)
    assert info.evaluations < 1.2 * info.evaluations_exhaustive


@pytest.mark.parametrize("which", ["paper", "curved"])
def test_curvature_assumption_holds_on_the_whole_table(paper, curved, which):
    """At the default resolution (1 deg x 5 mm, coarse 4 deg x 40 mm), every second difference
    between final-grid nodes of the table, where the search bounds cells (regular postures
    farther than EDGE_MM from the reach edge), is within the bound the search assumes from its
    coarse nodes (SAFETY x the largest coarse second difference), on every 3rd / 15th point."""
    job, search = paper if which == "paper" else curved
    job = C._subjob(job, np.arange(0, job.path.n, 3 if which == "paper" else 15))
    problem = PostureProblem(job, "shared", search)
    a, r = _grid(problem, 1.0, 5.0)
    coarse = C._coarse(problem, a, r, False, C.coarse_strides(a.size, r.size), _Stats(job.path.n))
    _, st, comp, q = C._values(job, a[:, None, None], r[None, :], False, joints=True)
    q5 = np.abs(q[..., 4])
    outer = opw_geometry(job.robot).c2 + opw_geometry(job.robot).r
    d = np.maximum(C._reach_distance(job, job.path.T_work_cl, a, r)[0],
                   C._reach_distance(job, np.eye(4)[None], a, r)[0])  # touch_off: both postures
    regular = ((st & C._IRREGULAR) == 0) & (q5 >= C.REGULAR_Q5_RAD) & (d < outer - C.EDGE_MM)
    da, dl = a[1] - a[0], r[1] - r[0]
    ok_a = np.roll(regular, 1, 0) & regular & np.roll(regular, -1, 0)
    d2a = np.abs(np.roll(comp, 1, 0) - 2 * comp + np.roll(comp, -1, 0)) / da ** 2
    ok_l = regular[:, 2:] & regular[:, 1:-1] & regular[:, :-2]
    d2l = np.abs(comp[:, 2:] - 2 * comp[:, 1:-1] + comp[:, :-2]) / dl ** 2
    seen_a = np.where(ok_a[..., None], d2a, 0.0).max(axis=(0, 1))
    seen_l = np.where(ok_l[..., None], d2l, 0.0).max(axis=(0, 1))
    assert ok_a.mean() > 0.3 and ok_l.mean() > 0.3  # the check covers much of the table
    assert np.all(seen_a <= C.SAFETY * coarse.curv_a)
    assert np.all(seen_l <= C.SAFETY * coarse.curv_l)


def test_out_of_reach_bound_is_rigorous(curved):
    """A cell the wrist-centre bound calls out of reach has no reachable final-grid node."""
    job, search = curved
    problem = PostureProblem(job, "shared", search)
    a, r = _grid(problem, 6.0, 40.0)
    an, ln = C._nodes(a.size, 15, True), C._nodes(r.size, 10, False)
    out, _ = C._out_of_reach(problem, a, r, an, ln)
    assert out.any()  # the test is not empty
    st = evaluate(job, a[:, None, None], r[None, :], joints=False).status
    unreachable = (st & 1) != 0
    for ka, kl, i in zip(*np.nonzero(out), strict=True):
        ja = np.arange(an[ka], an[ka + 1] + 1) % a.size
        block = unreachable[np.ix_(ja, np.arange(ln[kl], ln[kl + 1] + 1), [i])]
        assert block.all()


@pytest.mark.parametrize("which, configuration", [("paper", 2), ("curved", 0), ("curved", 2)])
def test_joint_limit_exclusion_holds_on_the_whole_table(paper, curved, which, configuration):
    """A cell the joint-limit bound calls infeasible for a point has no final-grid node there
    (edges included) that is reachable and within the joint limits, at the default resolution
    (1 deg x 5 mm, coarse 4 deg x 40 mm), on every 3rd / 15th point; and the bound excludes
    something (configuration 2 breaks the limits everywhere on both jobs; configuration 0 of the
    curved job near the reach edge, mostly, where nothing is excluded)."""
    job, search = paper if which == "paper" else curved
    job = C._subjob(job, np.arange(0, job.path.n, 3 if which == "paper" else 15))
    job = job.replace(configuration=configuration)
    problem = PostureProblem(job, "shared", search)
    a, r = _grid(problem, 1.0, 5.0)
    coarse = C._coarse(problem, a, r, False, C.coarse_strides(a.size, r.size), _Stats(job.path.n))
    st = evaluate(job, a[:, None, None], r[None, :], joints=False).status
    ok = (st & (C.Status.UNREACHABLE | C.Status.JOINT_LIMIT)) == 0  # (nA, nL, n)
    an, ln = coarse.a_nodes, coarse.l_nodes
    out = coarse.out_of_limits
    assert out.mean() > (0.5 if configuration == 2 else 0.001)
    within = np.zeros(out.shape, dtype=bool)  # some node of the cell is within the limits
    for ka in range(an.size - 1):
        ja = np.arange(an[ka], an[ka + 1] + 1) % a.size
        for kl in range(ln.size - 1):
            within[ka, kl] = ok[np.ix_(ja, np.arange(ln[kl], ln[kl + 1] + 1))].any(axis=(0, 1))
    assert not (out & within).any()


def test_optimize_certified_equals_exhaustive_and_reports_savings(paper):
    job, search = paper
    for grouping, bound in CASES:
        s = Settings(grouping=grouping, max_alpha_step_deg=bound, alpha_step_deg=4.0, rail_step_mm=25.0)
        cert = optimize(job, search, s)
        full = optimize(job, search, dataclasses.replace(s, exhaustive=True))
        assert cert.solution.grid_objective_mm == pytest.approx(full.solution.grid_objective_mm, abs=1e-9)
        assert cert.solution.objective_mm == pytest.approx(full.solution.objective_mm, abs=1e-9)
        d = cert.details()["search"]
        # per point with the step bound the table is streamed (faster there than the search)
        assert d["certified"] == (bound is None) and not full.details()["search"]["certified"]
        assert d["evaluations_saved"] == d["evaluations_exhaustive"] - d["evaluations"]
        assert d["evaluations_exhaustive"] == full.solution.evaluations_exhaustive
        if bound is not None:
            assert wrapped_step(cert.alpha).max() <= np.deg2rad(bound) + 1e-9


def test_auto_configuration_prunes_and_equals_exhaustive(curved):
    job, search = curved
    s = Settings(configuration="auto", alpha_step_deg=6.0, rail_step_mm=40.0)
    cert = optimize(job, search, s)
    full = optimize(job, search, dataclasses.replace(s, exhaustive=True))
    assert cert.job.configuration == full.job.configuration
    assert cert.solution.objective_mm == pytest.approx(full.solution.objective_mm, abs=1e-9)
    # configurations that are feasible somewhere but cannot beat the incumbent are skipped
    assert cert.configurations_beaten
    assert cert.configurations_beaten == cert.details()["search"]["configurations_beaten"]
    # their postures count among all the configurations' evaluations
    assert cert.evaluations_all > cert.solution.evaluations
    assert cert.details()["search"]["evaluations_all_configurations"] == cert.evaluations_all


def _tight_wrist(job):
    lim = job.robot.limits_rad.copy()
    lim[3] = np.deg2rad([-200.0, 200.0])
    return job.replace(robot=dataclasses.replace(job.robot, limits_rad=lim))


def test_wrist_sweep_fallback_is_certified_and_refined(paper):
    """Axis 4 limited to +-200 deg: the best shared alpha winds it too far on the closed
    contour. The fallback cell equals the exhaustive table's best fitting cell, and the
    refined answer is at least as good, feasible, and still fits."""
    job, search = paper
    job = _tight_wrist(job)
    grid = Settings(alpha_step_deg=5, rail_step_mm=50, method="grid")
    raw_full = optimize(job, search, dataclasses.replace(grid, exhaustive=True))
    raw = optimize(job, search, grid)
    assert raw.solution.objective_mm == pytest.approx(raw_full.solution.objective_mm, abs=1e-9)
    assert raw.solution.rail_mm == raw_full.solution.rail_mm
    assert raw.wrist_sweeps == []
    refined = optimize(job, search, dataclasses.replace(grid, method="exact"))
    assert refined.wrist_sweeps == []
    assert refined.solution.objective_mm <= raw.solution.objective_mm + 1e-12
    assert refined.solution.objective_mm < raw.solution.objective_mm - 1e-6  # it did refine
    ev = refined.evaluation
    assert np.all(ev.status == 0)
    assert float(ev.objective_mm) == pytest.approx(refined.solution.objective_mm, rel=1e-9)
    assert wrist_sweeps(job, refined.alpha, refined.solution.rail_mm, ev.q) == []


def test_a_compile_is_announced(monkeypatch, capsys):
    import millpose.errormodel as em
    from millpose import cli

    evaluate(load_preset("paper")[0], 0.1, 0.0)
    assert em.kernel_cached() is True  # loaded or compiled in this process: no message
    args = ["evaluate", "--preset", "paper", "--alpha-deg", "98.4", "--rail-mm", "-30.4"]
    assert cli.main(args) == 0
    assert "compiling" not in capsys.readouterr().err
    monkeypatch.setattr(em, "kernel_cached", lambda: False)  # as on a cold cache
    assert cli.main(args) == 0
    assert f"millpose: compiling kernels, once, about {em.COMPILE_SECONDS} s" in capsys.readouterr().err


@pytest.mark.parametrize("grouping", ["shared", "edge"])
def test_sub_cell_bounds_are_below_every_node_of_the_sub_cell(paper, paper_table, grouping):
    """The per-group structures split a needed cell into 2 x 2 sub-cells and refine only those
    whose bound can still win: every sub-cell bound is at most the exhaustive table's value
    (the sum over the unit's points) at every final-grid node of the sub-cell, corners included."""
    job, search = paper
    a, r, E = paper_table
    problem = PostureProblem(job, grouping, search)
    *_, search_ = C.certified_grid(problem, a, r)
    groups = problem.group_of_point
    units = [np.arange(job.path.n)] if grouping == "shared" else [np.flatnonzero(groups == k)
                                                                  for k in range(problem.n_groups)]
    sums = np.stack([E[:, :, m].sum(axis=2) for m in units])  # (units, nA, nL)
    split = np.argwhere(search_.done)
    assert split.size and (~search_.sub_done.transpose(0, 1, 3, 2)[search_.done]).any()  # some pruned
    checked = 0
    for ka, kl, u in split:
        A, L = search_._grid3(int(kl), np.array([ka]))
        for sa in (0, 1):
            for sl in (0, 1):
                ja = np.arange(A[0, sa], A[0, sa + 1] + 1) % a.size
                ll = np.arange(L[sl], L[sl + 1] + 1)
                assert search_.sub_lb[ka, kl, 2 * sa + sl, u] <= sums[u][np.ix_(ja, ll)].min() + 1e-9
                checked += 1
    assert checked >= 40


def test_many_groups_certified_equals_exhaustive(curved, curved_table):
    """One alpha per group with 7 groups of uneven length: a group's cell is refined only where
    its bound is below the group's best value in the table there and, with the other groups'
    lower bounds, below the incumbent; the answer is still the exhaustive table's."""
    from millpose.toolpath import ToolPath

    job, search = curved
    n = job.path.n
    cuts = np.sort(np.random.default_rng(7).choice(np.arange(10, n - 10), 6, replace=False))
    group = np.searchsorted(cuts, np.arange(n), side="right")
    path = ToolPath(job.path.T_work_cl, group, tuple("ABCDEFG"), source=job.path.source)
    problem = PostureProblem(job.replace(path=path), "edge", search)
    assert problem.n_groups == 7
    info = _same(problem, *curved_table, strides=(2, 4))
    assert info.evaluations < info.evaluations_exhaustive


@pytest.mark.parametrize("grouping", ["shared", "edge"])
def test_excluded_nodes_stay_infinite_and_refining_below_the_best_gives_the_constrained_optimum(
        paper, paper_table, grouping):
    """The ``exclude`` hook (a check the job leaves out, e.g. the lazy collision check): the
    nodes it names are infinite in the table, and refining below the best value found until
    nothing comes in (as millpose.optimize.lazy does) gives the exhaustive optimum of the table
    with those nodes infeasible."""
    job, search = paper
    a, r, E = paper_table
    problem = PostureProblem(job, grouping, search)

    def exclude(points, ja, ll):
        return (ja[:, None] + 3 * ll[None, :]) % 5 == 0

    excluded = exclude(None, np.arange(a.size), np.arange(r.size))
    reducer = _Reducer(problem, a, r.size)
    reducer.add(0, np.where(excluded[..., None], np.inf, E))
    obj, alpha_g, l = reducer.result()
    *_, s = C.certified_grid(problem, a, r, exclude=exclude)
    while True:
        before = s.info.evaluations
        s.run(below_mm=s.reducer.result()[0])
        if s.info.evaluations == before:
            break
    c_obj, c_alpha, c_l = s.reducer.result()
    assert c_obj == pytest.approx(obj, abs=1e-9) and c_l == l
    np.testing.assert_allclose(c_alpha, alpha_g, atol=1e-12)
    table = s.reducer.tot[None] if grouping == "shared" else s.reducer.per_group
    assert np.isfinite(table).any() and not np.isfinite(table[:, excluded]).any()


@pytest.mark.parametrize("bound_deg", [None, 5.0])
def test_per_point_refining_below_a_value_is_exact_up_to_it(paper, paper_table, bound_deg):
    """What the lazy collision check needs of ``run(below_mm=b)`` for the per-point structures:
    after it, every rail value's table value is its exhaustive value, or that is above ``b``;
    also for columns refined before for a smaller value (the search for the optimum) and as the
    values rise."""
    job, search = paper
    a, r, E = paper_table
    problem = PostureProblem(job, "point", search, None if bound_deg is None else np.deg2rad(bound_deg))
    exhaustive = _Reducer(problem, a, r.size)
    exhaustive.add(0, E)
    V = exhaustive.best  # (nL,) each rail value's exhaustive value (mean)
    *_, s = C.certified_grid(problem, a, r, strides=(2, 4))
    finite = np.sort(V[np.isfinite(V)])
    exact = []
    for b in finite[[0, finite.size // 8, finite.size // 2]]:
        s.run(below_mm=float(b))
        got = s.reducer.best
        assert np.all(got >= V - 1e-9)  # the table holds feasible values only
        upto = V <= b
        np.testing.assert_allclose(got[upto], V[upto], rtol=0, atol=1e-9)
        exact.append(int(upto.sum()))
    assert 1 <= exact[0] < exact[1] < exact[2]
