"""Collision geometry (issue 10): distances against coal (hpp-fcl), hand-built collisions, the
robot files' link bodies, the job syntax, the example job end to end and the export refusal.

coal is the oracle: its GJK distance (tolerance 1e-10) for separated bodies; where coal says the
bodies overlap only the classification is compared (our non-capsule pairs report ``-(r_a + r_b)``
when the cores overlap, not a penetration depth, and coal's EPA depth is not compared).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from millpose.cell import Cell, Tool
from millpose.config import job_from_dict, job_to_dict, load_job
from millpose.errormodel import Status, evaluate
from millpose.exceptions import InputError
from millpose.geometry import kernels as GK
from millpose.geometry.shapes import Body
from millpose.geometry.world import build_world, clearances, kernel_bodies, posed_bodies
from millpose.robot.kinematics import fk_frames
from millpose.robot.model import load_robot, shipped_robots

coal = pytest.importorskip("coal")
trimesh = pytest.importorskip("trimesh")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "collision_job" / "job.toml"


def _random_T(rng, spread=300.0):
    return np.block([[Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix(),
                      rng.uniform(-spread, spread, (3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])


def _shape(kind, rng):
    """(kernel kind, prm (8,), vertices, coal geometry) of a random body of that kind."""
    none = np.zeros((0, 3))
    if kind == "capsule":
        r, length = rng.uniform(20, 150), rng.uniform(0, 500)
        return GK.KIND_CAPSULE, np.array([0, 0, -length / 2, 0, 0, length / 2, r, 0.0]), none, \
            coal.Capsule(r, length)
    if kind == "box":
        h = rng.uniform(10, 300, 3)
        return GK.KIND_BOX, np.r_[h, np.zeros(5)], none, coal.Box(*(2 * h))
    if kind == "cylinder":
        r, h = rng.uniform(10, 200), rng.uniform(10, 300)
        return GK.KIND_CYLINDER, np.r_[r, h, np.zeros(6)], none, coal.Cylinder(r, 2 * h)
    hull = np.asarray(trimesh.convex.convex_hull(rng.normal(size=(30, 3)) * rng.uniform(30, 200, 3)).vertices)
    points = coal.StdVec_Vec3s()
    for p in hull:
        points.append(np.asarray(p, dtype=float))
    return GK.KIND_CONVEX, np.zeros(8), np.ascontiguousarray(hull), coal.Convex.convexHull(points, False, "")


def _coal_distance(a, Ta, b, Tb):
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-10
    req.gjk_max_iterations = 1000
    tf = [coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy()) for T in (Ta, Tb)]
    return coal.distance(a, tf[0], b, tf[1], req, coal.DistanceResult())


KINDS = ("capsule", "box", "cylinder", "convex")


@pytest.mark.parametrize("ka", KINDS)
@pytest.mark.parametrize("kb", KINDS)
def test_primitives_match_coal(ka, kb):
    """Random poses and sizes: separated pairs to 1e-6 mm (two cylinders, both curved, to 1e-5 mm:
    coal and millpose both run GJK there, and which is nearer the truth was not determined),
    overlapping pairs classified alike."""
    tol = 1e-5 if ka == kb == "cylinder" else 1e-6
    rng = np.random.default_rng(10 * KINDS.index(ka) + KINDS.index(kb))
    separated = overlapping = 0
    for _ in range(120):
        a, b = _shape(ka, rng), _shape(kb, rng)
        Ta, Tb = _random_T(rng), _random_T(rng)
        d = GK.distance_one(a[0], Ta, a[1], a[2], b[0], Tb, b[1], b[2])
        ref = _coal_distance(a[3], Ta, b[3], Tb)
        if ref > 1e-6:
            assert d == pytest.approx(ref, abs=tol), (ka, kb)
            separated += 1
        else:
            assert d <= 1e-9, (ka, kb, d, ref)
            overlapping += 1
    assert separated > 10 and overlapping > 10  # both regimes exercised


def test_touching_parallel_and_degenerate_cases():
    """Closed-form cases: parallel capsules, touching boxes, a capsule on a box face, a point-capsule."""
    e, none = np.eye(4), np.zeros((0, 3))
    cap = np.array([0, 0, -100, 0, 0, 100, 20, 0.0])
    T = np.eye(4)
    T[0, 3] = 70.0  # parallel capsules, axes 70 apart: 70 - 40 = 30
    d = GK.distance_one(GK.KIND_CAPSULE, e, cap, none, GK.KIND_CAPSULE, T, cap, none)
    assert d == pytest.approx(30.0)
    box = np.array([50.0, 50, 50, 0, 0, 0, 0, 0])
    T[0, 3] = 100.0  # two cubes touching face to face
    assert abs(GK.distance_one(GK.KIND_BOX, e, box, none, GK.KIND_BOX, T, box, none)) <= 1e-9
    T[0, 3] = 70.0  # a capsule parallel to a box face, 70 - 50 - 20 = 0 apart: touching
    d = GK.distance_one(GK.KIND_BOX, e, box, none, GK.KIND_CAPSULE, T, cap, none)
    assert d == pytest.approx(0.0, abs=1e-9)
    point = np.array([0, 0, 0, 0, 0, 0, 5.0, 0])  # a sphere of radius 5 (zero-length capsule)
    T[0, 3] = 60.0
    assert GK.distance_one(GK.KIND_BOX, e, box, none, GK.KIND_CAPSULE, T, point, none) == pytest.approx(5.0)
    ref = _coal_distance(coal.Box(100, 100, 100), e, coal.Sphere(5.0), T)
    assert GK.distance_one(GK.KIND_BOX, e, box, none, GK.KIND_CAPSULE, T, point, none) == pytest.approx(ref)


def _job_with(bodies_toml: str, tmp_path: Path, extra: str = ""):
    text = EXAMPLE.read_text()
    cut = text.index("[[tool.body]]")
    rest = text[text.index("[cell]"):]
    rest = rest[:rest.index("[workpiece]")] + rest[rest.index("[path]"):]
    path = tmp_path / "job.toml"
    path.write_text(text[:cut] + bodies_toml + "\n" + rest.replace("floor_z_mm = 0.0\n", extra))
    return load_job(path)[0]


def test_hand_built_collisions_and_free_configurations(tmp_path):
    """A box obstacle placed by hand at a known distance from the flange body: the classification
    at the clearance and the distance agree with coal."""
    job = _job_with('[[tool.body]]\nname = "puck"\nradius_mm = 50.0\nlength_mm = 20.0\n'
                    'xyz_mm = [0, 0, -300.0]\n', tmp_path)
    q = np.deg2rad([10.0, 20.0, 10.0, 30.0, 40.0, 50.0])
    T_global_tool = job.cell.T_global_base(0.0) @ fk_frames(job.robot, q)[5] @ job.tool.T_flange_tool
    T_global_puck = T_global_tool @ job.tool.bodies[0].T_frame_body
    for gap, collides in ((4.0, True), (9.9, True), (10.1, False), (250.0, False)):
        # a cube of 100 mm beside the puck along its x axis, `gap` mm from its rim
        T = T_global_puck.copy()
        T[:3, 3] += T[:3, 0] * (50.0 + gap + 50.0)
        cube = Body("cube", "box", T_frame_body=T, size_mm=[100.0, 100.0, 100.0], frame="global")
        j = job.replace(robot=dataclasses.replace(job.robot, bodies=()),
                        cell=dataclasses.replace(job.cell, obstacles=(cube,)))
        d, k = clearances(j, q, 0.0)
        ref = _coal_distance(coal.Cylinder(50.0, 20.0), T_global_puck, coal.Box(100, 100, 100), T)
        assert d[0] == pytest.approx(ref, abs=1e-6) and d[0] == pytest.approx(gap, abs=1e-6)
        assert build_world(j.robot, j.tool, j.cell).pair_names(int(k[0])) == ("puck", "cube")
        # the kernel's bit, through the posture's IK: the same classification
        T_work_tool = np.linalg.inv(j.cell.T_global_work) @ T_global_tool
        path = dataclasses.replace(j.path, T_work_cl=T_work_tool[None], group=np.zeros(1, dtype=int),
                                   group_names=("p",), engagement={})
        ev = evaluate(j.replace(path=path, wrench_cl=np.zeros(6), work_plane_clearance_mm=None), 0.0, 0.0)
        assert bool(ev.status[0] & Status.COLLISION) == collides, gap


@pytest.mark.parametrize("name", shipped_robots())
def test_robot_link_bodies(name, rng):
    """Each body lies within its link's reach, and every checked self-collision pair is free at the
    home posture (the excluded ones are the pairs joined through a short link)."""
    robot = load_robot(name)
    assert robot.bodies and {b.link for b in robot.bodies} == set(range(7))
    dh = robot.dh
    # distance from frame i's origin to its neighbours' (frames i - 1 and i + 1), from the DH rows
    joint_gap = np.hypot(dh[:, 1], dh[:, 2])  # row k: frame k -> frame k + 1
    for b in robot.bodies:
        i = b.link
        span = max(joint_gap[i - 1] if i >= 1 else 0.0, joint_gap[i] if i < 6 else 0.0)
        # the segment (a polytope's vertices) lies between the link's joints, give or take its
        # housings (500 mm: motors, counterweights), and the capsule is no fatter than the arm is long
        core = b.points_mm if b.shape == "capsule" else b.hull_vertices_mm
        assert b.shape in ("capsule", "mesh"), b.name
        assert np.linalg.norm(core, axis=1).max() <= span + 500.0, b.name
        assert b.radius_mm < 0.5 * joint_gap.sum(), b.name
    world = build_world(robot, Tool(np.eye(4)), Cell(np.eye(4)))
    self_pairs = [(world.bodies[i].link, world.bodies[j].link) for i, j in world.pairs]
    assert all(abs(a - b) >= 2 and (min(a, b), max(a, b)) not in robot.collision_exclude
               for a, b in self_pairs)
    d, _ = clearances(dataclasses.make_dataclass("J", ["robot", "tool", "cell"])(
        robot, Tool(np.eye(4)), Cell(np.eye(4))), np.zeros(6), 0.0)
    assert d[0] > 10.0  # the home posture is free of self-collision


SAMPLES = Path(__file__).resolve().parent / "data" / "robot_mesh_samples"


def _segment_distance(p, a, b):
    d = b - a
    t = np.clip((p - a) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * d, axis=1)


def _depth_inside(b: Body, p: np.ndarray) -> np.ndarray:
    """How deep the points ``p (k, 3)`` lie inside a capsule or a convex mesh body [mm]."""
    if b.shape == "capsule":
        return b.radius_mm - _segment_distance(p, *b.points_mm)
    from scipy.spatial import ConvexHull

    eq = ConvexHull(b.hull_vertices_mm).equations  # n.x + d <= 0 inside, |n| = 1
    return -(p @ eq[:, :3].T + eq[:, 3]).max(axis=1)


@pytest.mark.parametrize("name", shipped_robots())
def test_link_bodies_cover_the_mesh_sample(name):
    """Every stored vertex of a link's collision mesh (the ones nearest the bodies' surface, and
    some at random; see the CSV's header) lies inside the union of that link's bodies."""
    robot = load_robot(name)
    pts = np.loadtxt(SAMPLES / f"{name}.csv", delimiter=",", skiprows=3)
    for link in range(7):
        p = pts[pts[:, 0] == link, 1:]
        assert p.shape[0] >= 100
        inside = np.max([_depth_inside(b, p) for b in robot.bodies if b.link == link], axis=0)
        assert inside.min() >= -1e-6, (link, inside.min())


@pytest.mark.parametrize("name", shipped_robots())
def test_wrist_exclusions_cannot_touch(name):
    """An excluded pair (3, 5) or (3, 6) is one that cannot touch: links 4..6 turn about axes
    through the wrist centre, a fixed point of frame 3, so the link-5 and link-6 bodies stay within
    their reach from it, and the link-3 bodies stay farther than that plus the clearance."""
    robot = load_robot(name)
    F = fk_frames(robot, np.zeros(6))
    wc = F[3][:3, 3]  # the wrist centre: the origin of frame 4

    def local(link):
        return (np.linalg.inv(F[link - 1]) @ np.r_[wc, 1.0])[:3]

    w3 = local(3)
    near3 = min(float(_segment_distance(w3[None], *b.points_mm)[0]) - b.radius_mm
                for b in robot.bodies if b.link == 3)
    for link in (5, 6):
        if (3, link) not in robot.collision_exclude:
            continue
        w = local(link)
        reach = max(float(np.linalg.norm(b.points_mm - w, axis=1).max()) + b.radius_mm
                    for b in robot.bodies if b.link == link)
        assert near3 - reach > 10.0, (link, near3, reach)
        # and the bound holds at random postures (the wrist centre is fixed in frame 3)
        q = np.random.default_rng(link).uniform(-np.pi, np.pi, (200, 6))
        Fq = fk_frames(robot, q)
        w3q = np.einsum("pij,pj->pi", np.linalg.inv(Fq[:, 2]), Fq[:, 3, :, 3])
        assert np.allclose(w3q, np.r_[w3, 1.0], atol=1e-6)


ELBOW = Path(__file__).resolve().parent / "data" / "elbow_mesh_distances"
ELBOW_ROBOTS = sorted(p.stem for p in ELBOW.glob("*.csv"))


def _pair_clearance(robot, links, q):
    """The smallest distance over the checked body pairs between two links, at postures q."""
    sub = dataclasses.replace(robot, bodies=tuple(b for b in robot.bodies if b.link in links))
    job = dataclasses.make_dataclass("J", ["robot", "tool", "cell"])(sub, Tool(np.eye(4)), Cell(np.eye(4)))
    return clearances(job, q, 0.0)[0]


@pytest.mark.parametrize("name", ELBOW_ROBOTS)
def test_elbow_pair_against_the_meshes(name):
    """The elbow pair (2, 4) is checked, and the check is justified by the collision meshes'
    distances at 600 postures (coal, computed once: see the CSV's header): the bodies are never
    farther apart than the meshes (they enclose them), so every posture where the meshes come
    within the clearance is flagged; they are within 25 mm of the meshes, and flag none of the
    postures where the meshes are more than 50 mm apart."""
    robot = load_robot(name)
    assert (2, 4) not in robot.collision_exclude
    world = build_world(robot, Tool(np.eye(4)), Cell(np.eye(4)))
    links = {(world.bodies[i].link, world.bodies[j].link) for i, j in world.pairs}
    assert (2, 4) in links or (4, 2) in links
    table = np.loadtxt(ELBOW / f"{name}.csv", delimiter=",", skiprows=2)
    q, mesh = np.deg2rad(table[:, :6]), table[:, 6]
    d = _pair_clearance(robot, (2, 4), q)
    clearance = 10.0
    assert np.all(d <= mesh + 0.01), float(np.max(d - mesh))  # the table rounds to 1e-3 mm
    near, far = mesh < clearance, mesh > 50.0
    assert near.sum() > 50 and far.sum() > 200  # both regimes in the table
    assert np.all(d[near] < clearance)
    assert np.all(mesh[~near] - d[~near] < 25.0), float(np.max(mesh[~near] - d[~near]))
    assert not np.any(d[far] < clearance)
    # the whole robot's check flags them too (the pair is in the job's world)
    assert np.all(clearances(dataclasses.make_dataclass("J", ["robot", "tool", "cell"])(
        robot, Tool(np.eye(4)), Cell(np.eye(4))), q[near], 0.0)[0] < clearance)


# (q3, q4) [rad, exactly: another rounding takes another path] and two polytopes where the kernel's
# GJK, before the fix in gjk_distance, said "overlapping" (0 mm) for bodies apart (coal: 3.81 and
# 0.67 mm); found among 20000 random (q3, q4)
SLIVERS = {"abb_irb6640_185_280": (2.78520919332073, 2.648014864406697, "link 2 c", "link 4 b"),
           "abb_irb6660_205_190": (2.422328244111152, 1.3234688204127352, "link 2 d", "link 4 c")}


@pytest.mark.parametrize("name", ELBOW_ROBOTS)
def test_link_polytopes_match_coal(name, rng):
    """The kernel's GJK on the robot file's polytopes (links 2 and 4) against coal, at random
    relative poses and at a known hard one: it returned 0 mm for bodies apart (61.6 mm once, on an
    earlier fit) when a sliver tetrahedron followed a converged v (kernels.gjk_distance)."""
    robot = load_robot(name)
    polys = [b for b in robot.bodies if b.shape == "mesh"]
    assert {b.link for b in polys} == {2, 4}
    q3, q4, name_a, name_b = SLIVERS[name]

    def convex(v):
        points = coal.StdVec_Vec3s()
        for p in v:
            points.append(np.asarray(p, dtype=float))
        return coal.Convex.convexHull(points, False, "")

    q = np.zeros((401, 6))
    q[0, 2:4] = q3, q4
    q[1:, 2] = rng.uniform(*robot.limits_rad[2], 400)
    q[1:, 3] = rng.uniform(-np.pi, np.pi, 400)
    F = fk_frames(robot, q)
    z = np.zeros(8)
    checked = 0
    for k in range(q.shape[0]):
        a, b = rng.choice([p for p in polys if p.link == 2]), rng.choice([p for p in polys if p.link == 4])
        if k == 0:
            a, b = (next(p for p in polys if p.name == n) for n in (name_a, name_b))
        va, vb = np.ascontiguousarray(a.hull_vertices_mm), np.ascontiguousarray(b.hull_vertices_mm)
        Ta, Tb = np.ascontiguousarray(F[k, 1]), np.ascontiguousarray(F[k, 3])
        ref = _coal_distance(convex(va), Ta, convex(vb), Tb)
        for T1, v1, T2, v2 in ((Ta, va, Tb, vb), (Tb, vb, Ta, va)):
            d = GK.distance_one(GK.KIND_CONVEX, T1, z, v1, GK.KIND_CONVEX, T2, z, v2)
            if ref > 1e-6:
                assert d == pytest.approx(ref, abs=1e-6), (k, d, ref)
                checked += 1
            else:
                assert d <= 1e-9
    assert checked > 200


@pytest.mark.parametrize("name", ELBOW_ROBOTS)
def test_posture_queries_match_coal(name, rng):
    """The per-posture queries (broad phase, a polytope's enclosing capsule, GJK's early exits)
    against coal pair by pair, on a robot with capsules and polytopes: the smallest distance over
    the checked self-collision pairs (clearances), and the yes/no check just below and above it."""
    from millpose.transforms import frame_along

    robot = load_robot(name)
    cell = Cell(np.eye(4))
    world = build_world(robot, Tool(np.eye(4)), cell)
    geoms = []
    for b in world.bodies:
        if b.shape == "capsule":
            T, length = frame_along(*b.points_mm)
            geoms.append((coal.Capsule(b.radius_mm, float(length)), T))
        else:
            points = coal.StdVec_Vec3s()
            for p in b.hull_vertices_mm:
                points.append(np.asarray(p, dtype=float))
            geoms.append((coal.Convex.convexHull(points, False, ""), np.eye(4)))
        # ends and radius of a mesh's enclosing capsule hold its hull
        if b.shape == "mesh":
            ends, r = b.enclosing_capsule_mm
            assert np.all(_segment_distance(b.hull_vertices_mm, *ends) <= r)
    v = rng.uniform(robot.limits_rad[:, 0], robot.limits_rad[:, 1], (60, 6))
    q = robot.to_serial(v) if robot.limits_convention == "controller" else v
    F = np.concatenate([np.tile(np.eye(4), (60, 1, 1, 1)), fk_frames(robot, q)], axis=1)
    ref = np.array([min(_coal_distance(geoms[i][0], F[p, world.bodies[i].link] @ geoms[i][1],
                                       geoms[j][0], F[p, world.bodies[j].link] @ geoms[j][1])
                        for i, j in world.pairs) for p in range(60)])
    job = dataclasses.make_dataclass("J", ["robot", "tool", "cell"])(robot, Tool(np.eye(4)), cell)
    d, _ = clearances(job, q, 0.0)
    apart = ref > 1e-6
    assert apart.sum() > 10 and (~apart).sum() > 5
    np.testing.assert_allclose(d[apart], ref[apart], atol=1e-6)
    assert np.all(d[~apart] <= 1e-9)
    bodies = kernel_bodies(world, cell, np.eye(4), np.zeros(1))
    sc = GK.posture_scratch(bodies)
    for p in np.flatnonzero(apart):
        frames = np.ascontiguousarray(F[p, 1:])
        assert GK.posture_collides(bodies, frames, 0, ref[p] + 1e-3, sc)
        assert not GK.posture_collides(bodies, frames, 0, ref[p] - 1e-3, sc)


@pytest.mark.parametrize("name", shipped_robots())
def test_other_exclusions_touch_at_home(name):
    """An excluded pair other than the wrist-centre ones (3, 5), (3, 6) is one whose bodies are
    within the clearance at the home posture already (checking it would flag home): (4, 6), the
    forearm and the flange joined through the short wrist link."""
    robot = load_robot(name)
    for pair in robot.collision_exclude:
        if tuple(sorted(pair)) in ((3, 5), (3, 6)):
            continue
        assert _pair_clearance(dataclasses.replace(robot, collision_exclude=()), pair, np.zeros((1, 6)))[0] \
            < 10.0, pair


def test_round_trip_and_posed_bodies(tmp_path):
    """The example job's bodies survive job_to_dict -> job_from_dict bit for bit (a mesh inline),
    and posed_bodies returns every body in the global frame."""
    mesh = trimesh.creation.box(extents=[40.0, 50.0, 60.0])
    mesh.export(tmp_path / "clamp.stl")
    text = EXAMPLE.read_text() + ('\n[[obstacle]]\nname = "clamp"\nframe = "global"\nmesh = "clamp.stl"\n'
                                  'xyz_mm = [0.0, 1500.0, 400.0]\n')
    (tmp_path / "job.toml").write_text(text)
    job, search = load_job(tmp_path / "job.toml")
    doc = job_to_dict(job, search)
    job2, _ = job_from_dict(doc, "doc", Path("."))
    assert job_to_dict(job2, search) == doc
    assert [b.name for b in job2.cell.obstacles] == ["fixture", "clamp"]
    np.testing.assert_array_equal(job2.cell.obstacles[1].vertices_mm, job.cell.obstacles[1].vertices_mm)
    q = np.zeros((3, 6))
    posed = posed_bodies(job, q, 100.0)
    groups = {p.group for p in posed}
    assert groups == {"robot", "tool", "obstacle", "workpiece", "floor"}
    skin = next(p for p in posed if p.name == "skin")
    np.testing.assert_allclose(skin.T_global_body[:3, 3], job.cell.T_global_work[:3, :3] @ [350, 400, 1.5]
                               + job.cell.T_global_work[:3, 3])
    link = next(p for p in posed if p.group == "robot" and p.kind == "capsule")
    assert link.T_global_body.shape == (3, 4, 4)


BAD = {
    "shape key": ('[[obstacle]]\nname = "x"\nframe = "work"\nsphere_mm = 3.0\n',
                  r"unknown key `sphere_mm`"),
    "two shapes": ('[[obstacle]]\nframe = "work"\nbox_mm = [1, 1, 1]\ncylinder_mm = [1, 1]\n',
                   r"give one shape"),
    "missing mesh": ('[[obstacle]]\nframe = "work"\nmesh = "nope.stl"\n',
                     r"mesh file .*nope\.stl not found"),
    "negative radius": ('[[obstacle]]\nframe = "work"\ncylinder_mm = [-5.0, 10.0]\n',
                        r"radius must be > 0 mm"),
    "unknown frame": ('[[obstacle]]\nframe = "tool"\nbox_mm = [1, 1, 1]\n',
                      r"`frame` must be one of 'work', 'global'"),
    "bad mesh type": ('[[obstacle]]\nframe = "work"\nmesh = "x.step"\n',
                      r"must be an \.stl, \.obj or \.ply file"),
    "clearance": ('[constraints]\ncollision_clearance_mm = -1.0\n',
                  r"`collision_clearance_mm` must be >= 0"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_inputs_are_one_line(case, tmp_path):
    snippet, match = BAD[case]
    text = EXAMPLE.read_text()
    if snippet.startswith("[constraints]"):
        text = text.replace("collision_clearance_mm = 10.0\n", snippet.split("\n", 1)[1])
    else:
        text += "\n" + snippet
    (tmp_path / "job.toml").write_text(text)
    with pytest.raises(InputError, match=match) as err:
        load_job(tmp_path / "job.toml")
    assert "\n" not in str(err.value)


def test_example_end_to_end(tmp_path):
    """Without the check the optimum collides; with it the optimum keeps the clearance at every
    point and along the dense MoveL replay; export rapid refuses the colliding one unless --force."""
    from millpose.cli import main
    from millpose.optimize.solve import Settings
    from millpose.pipeline import run_optimize
    from millpose.results import Result, write_result

    job, search = load_job(EXAMPLE)
    settings = Settings(alpha_step_deg=10.0, rail_step_mm=50.0)
    off = run_optimize(job.replace(collision_check=False), search, settings)
    flagged = Result.create(job, off.alpha, off.rail_mm)  # the same posture, checked
    assert flagged.collisions
    on = run_optimize(job, search, settings)
    assert on.clearance is not None and not on.collisions
    assert np.all(on.clearance["min_clearance_mm"] >= job.collision_clearance_mm)
    assert on.clearance["path"]["min_clearance_mm"] >= job.collision_clearance_mm
    doc = on.to_document()
    assert all(p["min_clearance_mm"] >= 10.0 and len(p["closest_pair"]) == 2 for p in doc["points"])
    assert doc["collision"]["collides"] is False
    write_result(flagged, tmp_path / "bad.json")
    assert main(["export", "rapid", str(tmp_path / "bad.json"), "--out", str(tmp_path / "a.mod")]) == 2
    assert not (tmp_path / "a.mod").exists()
    assert main(["export", "rapid", str(tmp_path / "bad.json"), "--out", str(tmp_path / "a.mod"),
                 "--force"]) == 0
    write_result(on, tmp_path / "good.json")
    assert main(["export", "rapid", str(tmp_path / "good.json"), "--out", str(tmp_path / "b.mod")]) == 0


def test_kernel_arrays_of_a_world_without_pairs():
    """A job without bodies (old job files) gets no pairs: the kernel's check is skipped."""
    robot = dataclasses.replace(load_robot("abb_irb6660_205_190"), bodies=())
    world = build_world(robot, Tool(np.eye(4)), Cell(np.eye(4)))
    assert world.n_pairs == 0
    assert kernel_bodies(world, Cell(np.eye(4)), np.eye(4), np.zeros(2)).T_base_fixed.shape == (2, 0, 4, 4)


def _coal_body(pb, k):
    """coal geometry and pose of posed body ``pb`` at posture ``k`` (fixed bodies: one pose)."""
    T = pb.T_global_body if pb.T_global_body.ndim == 2 else pb.T_global_body[k]
    p = pb.params
    if pb.kind == "capsule":
        return coal.Capsule(p["radius_mm"], p["length_mm"]), T
    if pb.kind == "box":
        return coal.Box(*p["size_mm"]), T
    if pb.kind == "cylinder":
        return coal.Cylinder(p["radius_mm"], p["length_mm"]), T
    if pb.kind == "plane":  # the floor: the solid half space below z = z_mm
        return coal.Halfspace(np.array([0.0, 0.0, 1.0]), p["z_mm"]), np.eye(4)
    assert pb.kind == "mesh", pb.kind  # checked through its convex hull
    key = id(p["vertices_mm"])
    if key not in _HULLS:
        points = coal.StdVec_Vec3s()
        for v in p["vertices_mm"]:
            points.append(np.asarray(v, dtype=float))
        _HULLS[key] = (coal.Convex.convexHull(points, False, ""), p["vertices_mm"])
    return _HULLS[key][0], T


_HULLS: dict = {}


def _pair_distance(a, b, k):
    ga, Ta = _coal_body(a, k)
    gb, Tb = _coal_body(b, k)
    return _coal_distance(ga, Ta, gb, Tb)


def test_the_broad_phase_drops_no_closest_pair():
    """The scan's early outs (group and body spheres, the floor's half space, a box's face normals)
    against brute force: coal on every checked pair of the collision example (tool, skin,
    fixture, floor and links) at random postures, for all pairs and for the floor's and the
    boxes' pairs alone (so that each early out decides the minimum somewhere); the smallest
    distance agrees, and where coal sees an overlap the scan reports contact."""
    job, _ = load_job(EXAMPLE)
    world = build_world(job.robot, job.tool, job.cell)
    rng = np.random.default_rng(11)
    free = job.replace(collision_check=False)
    alpha = rng.uniform(0, 2 * np.pi, (40, job.path.n))
    rail = -600.0
    ev = evaluate(free, alpha, rail, joints=True)
    q = ev.q[ev.status == 0][::37][:40]
    assert len(q) >= 20
    posed = posed_bodies(job, q, rail)
    kinds = np.array([b.kind for b in posed])
    for only in (None, "plane", "box"):
        pairs = world.pairs if only is None else world.pairs[(kinds[world.pairs] == only).any(axis=1)]
        assert len(pairs)
        d, _ = clearances(job, q, rail, world=dataclasses.replace(world, pairs=np.ascontiguousarray(pairs)))
        for k in range(len(q)):
            ref = min(_pair_distance(posed[i], posed[j], k) for i, j in pairs)
            if ref > 1e-6:
                assert d[k] == pytest.approx(ref, abs=1e-5), (only, k)
            else:
                assert d[k] <= 1e-6, (only, k)
