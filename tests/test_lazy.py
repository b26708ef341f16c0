"""The lazy collision check (millpose.optimize.lazy) against the check in the kernel.

The certified search ranks postures without the collision check and enforces it on the
candidates, best first. Its grid optimum must be the exhaustive table's with the check in the
kernel, for shared alpha, one alpha per edge and one alpha per point (free and with the
alpha-step bound), on the paper job (whose unconstrained optimum collides: link 2 folds onto
link 4) and on the collision example (a fixture under the skin).
"""

from pathlib import Path

import numpy as np
import pytest

from millpose.config import load_job, load_preset
from millpose.errormodel import Status, evaluate
from millpose.exceptions import InfeasibleError
from millpose.optimize.exact import _dp_path, _full_circle, _window
from millpose.optimize.lazy import CollisionCheck, PointColumns, _bisection, excluder, first_fitting
from millpose.optimize.problem import PostureProblem
from millpose.optimize.solve import Settings, optimize

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "collision_job" / "job.toml"


@pytest.fixture(scope="module")
def paper():
    job, search = load_preset("paper")
    return job.replace(collision_check=True), search


def _grid_optimum(job, search, **kw):
    r = optimize(job, search, Settings(refine=False, **kw))
    return r.solution.objective_mm, r.solution.rail_mm, np.rad2deg(r.solution.alpha_group)


@pytest.mark.parametrize("grouping", ["shared", "edge"])
def test_lazy_equals_the_kernel_check_on_the_paper_job(paper, grouping):
    job, search = paper
    res = dict(alpha_step_deg=4.0, rail_step_mm=20.0, grouping=grouping)
    f_lazy, l_lazy, a_lazy = _grid_optimum(job, search, **res)
    f_kernel, l_kernel, a_kernel = _grid_optimum(job, search, exhaustive=True, **res)
    f_free, _, _ = _grid_optimum(job.replace(collision_check=False), search, **res)
    assert f_free < f_kernel - 0.05  # the check decides here: the free optimum collides
    assert f_lazy == pytest.approx(f_kernel, abs=1e-9)
    assert l_lazy == pytest.approx(l_kernel, abs=1e-9)
    np.testing.assert_allclose(a_lazy, a_kernel, atol=1e-9)
    # refined alike (the lazy refinement takes each level's best candidate the check passes),
    # and the lazy answer really is free: the kernel's check passes at every point
    lazy = optimize(job, search, Settings(**res))
    kernel = optimize(job, search, Settings(exhaustive=True, **res))
    assert lazy.solution.objective_mm == pytest.approx(kernel.solution.objective_mm, abs=1e-9)
    assert lazy.solution.objective_mm <= f_lazy + 1e-12
    assert not np.any(lazy.evaluation.status)


@pytest.mark.parametrize("grouping", ["shared", "edge"])
def test_lazy_equals_the_kernel_check_on_the_collision_example(grouping):
    job, search = load_job(EXAMPLE)
    res = dict(alpha_step_deg=10.0, rail_step_mm=50.0, grouping=grouping)
    lazy = _grid_optimum(job, search, **res)
    kernel = _grid_optimum(job, search, exhaustive=True, **res)
    assert lazy[0] == pytest.approx(kernel[0], abs=1e-9)
    assert lazy[1] == pytest.approx(kernel[1], abs=1e-9)
    np.testing.assert_allclose(lazy[2], kernel[2], atol=1e-9)


def test_auto_configuration_prunes_and_agrees(paper):
    """Under --configuration auto the lazy search prunes by the incumbent and still agrees."""
    job, search = paper
    res = dict(alpha_step_deg=10.0, rail_step_mm=50.0, configuration="auto")
    lazy = optimize(job, search, Settings(refine=False, **res))
    kernel = optimize(job, search, Settings(refine=False, exhaustive=True, **res))
    assert lazy.problem.job.configuration == kernel.problem.job.configuration
    assert lazy.solution.objective_mm == pytest.approx(kernel.solution.objective_mm, abs=1e-9)


def test_the_check_agrees_with_the_kernel(paper):
    """CollisionCheck.free on random candidates = no COLLISION bit from the kernel's check."""
    job, _ = paper
    rng = np.random.default_rng(3)
    alpha = rng.uniform(0, 2 * np.pi, 400)
    rail = rng.uniform(-900, 400, 400)
    check = CollisionCheck(job)
    pts = np.arange(job.path.n)
    free = check.free(pts, alpha, rail)
    st = evaluate(job, alpha[:, None], rail, joints=False).status
    kernel_free = ~np.any((st & Status.COLLISION) != 0, axis=1)
    assert 0 < free.sum() < free.size  # both kinds occur
    np.testing.assert_array_equal(free, kernel_free)
    assert check.postures < free.size * job.path.n  # it stopped early on the colliding ones
    # the search's pre-check only excludes nodes that really collide
    ja, ll = np.arange(0, 360, 7), np.arange(0, 261, 13)
    A, R = np.deg2rad(np.arange(360.0)), np.linspace(-900, 400, 261)
    out = excluder(check, A, R)(None, ja, ll)
    st = evaluate(job, A[ja][:, None, None], R[ll][None, :], joints=False).status
    collides = np.any((st & Status.COLLISION) != 0, axis=2)
    assert out.any() and not np.any(out & ~collides)


def test_first_fitting_checks_everything_before_the_first_fit():
    seen = []

    def dear(a, l):
        seen.extend(a.tolist())
        return a >= 10

    a = np.arange(40)
    r = first_fitting(a, a, lambda a, l: a % 3 != 0, dear)
    assert r[10] == 1 and all(r[k] == 0 for k in range(10))  # 0..9 checked, none fits
    assert set(seen) >= {k for k in range(10) if k % 3}  # the cheap check spared the others
    assert np.all(r[a % 3 == 0] == 0)
    assert sorted(_bisection(13).tolist()) == list(range(13))


@pytest.mark.parametrize("grouping, bound", [("shared", None), ("point", None), ("point", 5.0)])
def test_everything_colliding_is_one_clear_error(paper, grouping, bound):
    job, search = paper
    with pytest.raises(InfeasibleError, match="collision bodies closer than 3000 mm"):
        optimize(job.replace(collision_clearance_mm=3000.0), search,
                 Settings(alpha_step_deg=20.0, rail_step_mm=100.0, grouping=grouping,
                          max_alpha_step_deg=bound))


POINT = [None, 5.0]  # free per point, and |d alpha| <= 5 deg


@pytest.mark.parametrize("bound", POINT)
def test_lazy_per_point_equals_the_kernel_check_on_the_paper_job(paper, bound):
    job, search = paper
    res = dict(alpha_step_deg=6.0, rail_step_mm=40.0, grouping="point", max_alpha_step_deg=bound)
    lazy = optimize(job, search, Settings(refine=False, **res))
    kernel = optimize(job, search, Settings(refine=False, exhaustive=True, **res))
    free = optimize(job.replace(collision_check=False), search, Settings(refine=False, **res))
    f = kernel.solution.objective_mm
    assert free.solution.objective_mm < f - 0.005  # the check decides: a free best posture collides
    assert lazy.solution.objective_mm == pytest.approx(f, abs=1e-9)
    assert lazy.solution.rail_mm == pytest.approx(kernel.solution.rail_mm, abs=1e-9)
    np.testing.assert_allclose(lazy.alpha, kernel.alpha, atol=1e-9)
    assert not np.any(lazy.evaluation.status)
    # lazy counts its columns and checks: more than the search without the check
    assert lazy.solution.evaluations > free.solution.evaluations


@pytest.mark.parametrize("bound", POINT)
def test_lazy_per_point_equals_the_kernel_check_on_the_collision_example(bound):
    job, search = load_job(EXAMPLE)
    for refine in (False, True):
        res = dict(alpha_step_deg=10.0, rail_step_mm=50.0, grouping="point", max_alpha_step_deg=bound,
                   refine=refine)
        lazy = optimize(job, search, Settings(**res)).solution
        kernel = optimize(job, search, Settings(exhaustive=True, **res)).solution
        assert lazy.objective_mm == pytest.approx(kernel.objective_mm, abs=1e-9)
        assert lazy.rail_mm == pytest.approx(kernel.rail_mm, abs=1e-9)


@pytest.mark.parametrize("bound", [None, 20.0])
def test_auto_configuration_per_point_prunes_and_agrees(paper, bound):
    """With the step bound the first configuration streams its table and the others (with
    an incumbent) run the certified search, both lazily."""
    job, search = paper
    res = dict(alpha_step_deg=10.0, rail_step_mm=50.0, configuration="auto", grouping="point",
               refine=False, max_alpha_step_deg=bound)
    lazy = optimize(job, search, Settings(**res))
    kernel = optimize(job, search, Settings(exhaustive=True, **res))
    assert lazy.problem.job.configuration == kernel.problem.job.configuration
    assert lazy.solution.objective_mm == pytest.approx(kernel.solution.objective_mm, abs=1e-9)
    assert lazy.configurations_beaten  # the incumbent pruned some configuration


@pytest.mark.parametrize("bound", POINT)
def test_a_rail_value_settled_from_its_column_is_the_kernel_checks(paper, bound):
    """PointColumns.value against the column with the check in the kernel (each point's
    minimum, or the DP with backtracking), at rail values where the check changes the value,
    where a point collides at every alpha, and with a cap below the value."""
    job, search = paper
    alpha = np.deg2rad(np.arange(0.0, 360.0, 6.0))
    problem = PostureProblem(job, "point", search, None if bound is None else np.deg2rad(bound))
    w = _window(problem, alpha[1] - alpha[0])
    check = CollisionCheck(job)
    columns = PointColumns(check, job.replace(collision_check=False), alpha, stiffness_only=False,
                           w=w, wrap=_full_circle(problem, alpha))
    kinds = set()
    for rail in (-860.0, -740.0, -500.0, 0.0):
        ev = evaluate(job, alpha[:, None], rail, joints=False)
        E = np.where(ev.status != 0, np.inf, ev.error_mm)  # (nA, n) with the check
        if w is None:
            want, idx = E.min(axis=0).sum() / job.path.n, np.argmin(E, axis=0)
        else:
            want, idx = _dp_path(E.T, w, True)
            want /= job.path.n
        got, ja = columns.value(rail)
        free = np.where(evaluate(job.replace(collision_check=False), alpha[:, None], rail,
                                 joints=False).status != 0, np.inf, ev.error_mm)
        if not np.isfinite(want):
            assert got == np.inf and ja is None
            kinds.add("infinite")
            continue
        assert got == pytest.approx(want, abs=1e-12)
        np.testing.assert_array_equal(ja, idx)
        if w is None and free.min(axis=0).sum() / job.path.n < want - 1e-9:
            kinds.add("changed")
        capped, none = columns.value(rail, cap=want - 1e-3)
        assert none is None and want - 1e-3 < capped <= want + 1e-12
    assert check.postures < 4 * alpha.size * job.path.n and check.hits.sum() > 0
    assert "infinite" in kinds and (bound is not None or "changed" in kinds)
