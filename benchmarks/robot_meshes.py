"""The ABB robots' elbow: polytope bodies for links 2 and 4 fitted to the ROS-Industrial collision
meshes, and the measurement that justifies checking the pair (2, 4) (issue 10).

Links 2 (lower arm) and 4 (forearm) meet at the elbow; their relative pose depends on q3 and q4
alone. Capsules (the other links' bodies) stand 80-130 mm proud of these meshes' flat faces, so the
robot files used to exclude the pair. Here each link's collision mesh (placed in its DH frame, see
:func:`placed_meshes`) is cut into pieces (k-means on the centroids of its triangles, subdivided to
edges <= 60 mm) and each piece is enclosed by a convex polytope: an intersection of supporting
planes of the piece's hull, refined until no polytope vertex lies more than ``EPS_MM`` outside
that hull (:func:`outer_polytope`), then grown by 0.1 mm and rounded to 0.1 mm. The polytopes
cover every triangle of the mesh, so their distance never exceeds the meshes' (the check is
conservative by construction) and is within about 2 ``EPS_MM`` of it where the mesh is locally
convex.

The meshes are not shipped; the script reads them from a clone of the cited repository with
``git show <commit>:<path>``::

    git clone https://github.com/ros-industrial/abb_experimental   # IRB 6660 (PR 113 @16111c9)
    git clone https://github.com/ros-industrial/abb                # IRB 6640 (@77db19b)
    python benchmarks/robot_meshes.py fit abb_irb6660_205_190 --git abb_experimental
    python benchmarks/robot_meshes.py measure abb_irb6660_205_190 --git abb_experimental --n 5000
    python benchmarks/robot_meshes.py paper abb_irb6660_205_190 --git abb_experimental
    python benchmarks/robot_meshes.py samples abb_irb6660_205_190 --git abb_experimental
    python benchmarks/robot_meshes.py table abb_irb6660_205_190 --git abb_experimental

``fit`` prints the ``[[body]]`` tables of links 2 and 4 (the robot files hold them);
``measure`` prints (a) conservative: the postures where the meshes come closer than the 10 mm
clearance that the bodies do not flag, (b) useful: the fraction of postures flagged where the
meshes are farther apart than 50 mm, over random in-limit postures and over a (q3, q4) grid;
``paper`` (the IRB 6660) solves the paper preset's case 1 with the check off and on and prints the
meshes' distances per link pair at the optimum;
``samples`` rewrites the link-2 and link-4 rows of ``tests/data/robot_mesh_samples/<robot>.csv``;
``table`` writes ``tests/data/elbow_mesh_distances/<robot>.csv`` (the mesh distances that
tests/test_geometry.py checks the bodies against). Needs coal and trimesh (test dependencies).
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import subprocess
from pathlib import Path

import numpy as np
import trimesh
from scipy.cluster.vq import kmeans2
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from millpose.cell import Cell, Tool
from millpose.geometry.shapes import Body
from millpose.geometry.world import clearances
from millpose.robot.kinematics import fk_frames, within_limits
from millpose.robot.model import RobotModel, load_robot
from millpose.transforms import inv, make_T

ROOT = Path(__file__).resolve().parents[1]
CLEARANCE_MM = 10.0
FAR_MM = 50.0
EPS_MM = 6.0  # a polytope stays within this of its piece's hull
MERGE_MM = 1.0  # polytope vertices closer than this are merged into one
GROW_MM = 1.2  # planes pushed out first, so that merging and rounding (to 0.1 mm) keep it enclosing
EDGE_MM = 60.0

# commit, the URDF joint-origin chain (m, axis; tests/test_kinematics.py), the mesh paths
SOURCES = {
    "abb_irb6660_205_190": {
        "cite": "ROS-Industrial abb_experimental PR 113 @16111c9 (Apache-2.0)",
        "commit": "16111c9",
        "chain": [((0, 0, 0.8145), (0, 0, 1)), ((0.300, 0, 0), (0, 1, 0)), ((0, 0, 0.700), (0, 1, 0)),
                  ((0, 0, 0.280), (1, 0, 0)), ((0.893, 0, 0), (0, 1, 0)), ((0.200, 0, 0), (1, 0, 0))],
        "meshes": ["abb_irb6660_support/meshes/irb6660/collision/base_link.stl",
                   "abb_irb6660_support/meshes/irb6660/collision/link_1.stl",
                   "abb_irb6660_support/meshes/irb6660_205_190/collision/link_2.stl",
                   "abb_irb6660_support/meshes/irb6660/collision/link_3.stl",
                   "abb_irb6660_support/meshes/irb6660_205_190/collision/link_4.stl",
                   "abb_irb6660_support/meshes/irb6660/collision/link_5.stl",
                   "abb_irb6660_support/meshes/irb6660/collision/link_6.stl"],
        "pieces": {2: 8, 4: 3},  # link 2 is a fork (not convex: 0.46 of its hull's volume)
    },
    "abb_irb6640_185_280": {
        "cite": "ROS-Industrial abb kinetic-devel @77db19b (Apache-2.0)",
        "commit": "77db19b",
        "chain": [((0, 0, 0.780), (0, 0, 1)), ((0.320, 0, 0), (0, 1, 0)), ((0, 0, 1.075), (0, 1, 0)),
                  ((0, 0, 0.200), (1, 0, 0)), ((1.392, 0, 0), (0, 1, 0)), ((0.200, 0, 0), (1, 0, 0))],
        "meshes": ["abb_irb6640_support/meshes/irb6640_185_280/collision/base_link.stl"]
        + [f"abb_irb6640_support/meshes/irb6640_185_280/collision/link_{i}.stl" for i in range(1, 7)],
        "pieces": {2: 3, 4: 3},  # both meshes convex; pieces for the broad phase
    },
    "kuka_kr120_r2500_pro": {  # capsules only (the pair is checked): `measure` only
        "cite": "ROS-Industrial kuka_experimental melodic-devel @e78bbd1 (Apache-2.0; package BSD)",
        "commit": "e78bbd1",
        "chain": [((0, 0, 0.675), (0, 0, -1)), ((0.350, 0, 0), (0, 1, 0)), ((1.150, 0, 0), (0, 1, 0)),
                  ((1.000, 0, -0.041), (-1, 0, 0)), ((0, 0, 0), (0, 1, 0)), ((0, 0, 0), (-1, 0, 0)),
                  ((0.215, 0, 0), None)],  # the last: link_6 -> flange, fixed
        "meshes": ["kuka_kr120_support/meshes/kr120r2500pro/collision/base_link.stl"]
        + [f"kuka_kr120_support/meshes/kr120r2500pro/collision/link_{i}.stl" for i in range(1, 7)],
        "pieces": {},
    },
}
LINKS = (2, 4)


# -- the meshes in the DH frames ---------------------------------------------------------------

def _urdf_frames(chain, q: np.ndarray) -> np.ndarray:
    """``T_base_link_i`` (i = 0..6) of the URDF chain: Trans(origin) Rot(axis, q_i), mm (a fixed
    joint, axis None, after link 6 is left out)."""
    T = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
    out = [T.copy()]
    for i, (xyz, axis) in enumerate(chain):
        if axis is None:
            continue
        T = T @ make_T(np.eye(3), np.asarray(xyz, dtype=float) * 1000.0)
        R = Rotation.from_rotvec(np.asarray(axis, float) * q[..., i, None]).as_matrix()
        T = T @ make_T(R, np.zeros(3))
        out.append(T.copy())
    return np.stack(out, axis=-3)


def dh_frames(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """``T_base_i`` (i = 0..6; 0 the base), ``(..., 7, 4, 4)``."""
    F = fk_frames(robot, q)
    return np.concatenate([np.broadcast_to(np.eye(4), F.shape[:-3] + (1, 4, 4)), F], axis=-3)


def placed_meshes(name: str, robot: RobotModel, git: Path) -> list[trimesh.Trimesh]:
    """Each link's collision mesh (URDF link frame, m) in its DH frame [mm]: ``T_dh_urdf`` is
    ``inv(T_base_dh(q)) @ T_base_urdf(q)``, the same at every q (checked to 1e-9 mm)."""
    src = SOURCES[name]
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (200, 6))
    T = inv(dh_frames(robot, q)) @ _urdf_frames(src["chain"], q)
    spread = float(np.abs(T - T[0]).max())
    if spread > 1e-9:
        raise SystemExit(f"T_dh_urdf is not constant ({spread:g} mm): the DH table and the URDF differ")
    out = []
    for i, path in enumerate(src["meshes"]):
        data = subprocess.run(["git", "-C", str(git), "show", f"{src['commit']}:{path}"], check=True,
                              capture_output=True).stdout
        mesh = trimesh.load(io.BytesIO(data), file_type="stl", force="mesh")
        mesh.apply_scale(1000.0)
        mesh.apply_transform(T[0, i])
        out.append(mesh)
    return out


# -- the fit --------------------------------------------------------------------------------------

def outer_polytope(points: np.ndarray, eps_mm: float, grow_mm: float = 0.0) -> tuple[np.ndarray, float]:
    """Vertices of a convex polytope that contains the hull of ``points`` and lies within
    ``eps_mm`` of it: the points' box along their principal axes, cut by the hull's facet planes
    one at a time (each time the plane that the polytope vertex farthest outside the hull violates
    most) until every vertex is within ``eps_mm``; all planes then pushed out by ``grow_mm``.
    Every plane supports the hull, so the polytope contains it. Returns the vertices and the
    largest distance of one outside the hull (before growing)."""
    hull = ConvexHull(points)
    facets = hull.equations  # n.x + d <= 0 inside, |n| = 1
    axes = np.linalg.svd(points - points.mean(axis=0))[2]
    D = np.vstack([axes, -axes])
    H = np.c_[D, -(points @ D.T).max(axis=0)]
    inside = points[hull.vertices].mean(axis=0)
    for _ in range(1000):
        V = HalfspaceIntersection(H, inside).intersections
        excess = V @ facets[:, :3].T + facets[:, 3]
        worst = int(np.argmax(excess.max(axis=1)))
        err = float(excess[worst].max())
        if err <= eps_mm:
            break
        H = np.vstack([H, facets[int(np.argmax(excess[worst]))]])
    H = H.copy()
    H[:, 3] -= grow_mm
    V = HalfspaceIntersection(H, inside).intersections
    return V[ConvexHull(V).vertices], err


def merged(V: np.ndarray, tol_mm: float) -> np.ndarray:
    """One vertex of each cluster closer than ``tol_mm``: the support function drops by at most
    ``tol_mm`` in every direction (so a polytope grown by more still encloses what it did)."""
    keep: list[np.ndarray] = []
    for p in V:
        if all(np.linalg.norm(p - k) >= tol_mm for k in keep):
            keep.append(p)
    return np.array(keep)


def _pieces(mesh: trimesh.Trimesh, k: int, seed: int = 0) -> list[np.ndarray]:
    """The vertex sets of k groups of the mesh's triangles (subdivided to edges <= EDGE_MM),
    grouped by k-means on their centroids: every triangle lies in one group."""
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, EDGE_MM)
    labels = np.zeros(len(f), dtype=int) if k == 1 else kmeans2(v[f].mean(axis=1), k, seed=seed,
                                                                     minit="++")[1]
    return [v[np.unique(f[labels == g])] for g in range(k) if np.any(labels == g)]


def fit(name: str, meshes: list[trimesh.Trimesh]) -> list[Body]:
    """The polytope bodies of links 2 and 4, named ``link <i> <letter>`` along k-means' order."""
    out = []
    for link, k in SOURCES[name]["pieces"].items():
        for g, pts in enumerate(_pieces(meshes[link], k)):
            V, _ = outer_polytope(pts, EPS_MM, GROW_MM)
            V = np.round(merged(V, MERGE_MM), 1)
            hull = trimesh.convex.convex_hull(V)
            out.append(Body(name=f"link {link} {'abcdefghij'[g]}", shape="mesh", link=link,
                            vertices_mm=np.asarray(hull.vertices), faces=np.asarray(hull.faces)))
    return out


def _rows(items, per_line: int, fmt) -> str:
    lines = [", ".join(fmt(x) for x in items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "[\n  " + ",\n  ".join(lines) + ",\n]"


def toml_of(bodies: list[Body]) -> str:
    """The ``[[body]]`` tables of the bodies (what the robot file holds)."""
    out = []
    for b in bodies:
        def vertex(p):
            return "[" + ", ".join(f"{c:.1f}" for c in p) + "]"

        def face(t):
            return "[" + ", ".join(str(int(c)) for c in t) + "]"

        out.append(f'[[body]]\nname = "{b.name}"\nlink = {b.link}\n'
                   f"mesh_vertices_mm = {_rows(list(b.vertices_mm), 4, vertex)}\n"
                   f"mesh_faces = {_rows(list(b.faces), 8, face)}\n")
    return "\n".join(out)


# -- the measurement ------------------------------------------------------------------------------

def _coal_bvh(mesh: trimesh.Trimesh):
    import coal

    b = coal.BVHModelOBBRSS()
    b.beginModel(len(mesh.faces), len(mesh.vertices))
    b.addVertices(np.ascontiguousarray(mesh.vertices, dtype=float))
    b.addTriangles(np.ascontiguousarray(mesh.faces, dtype=np.int64))
    b.endModel()
    return b


def mesh_distance(meshes: list[trimesh.Trimesh], robot: RobotModel, q: np.ndarray,
                  links: tuple[int, int] = LINKS) -> np.ndarray:
    """Distance [mm] between the meshes of two links (the elbow's 2 and 4) at each posture (coal,
    BVH of the triangles); 0 where they intersect."""
    import coal

    g2, g4 = _coal_bvh(meshes[links[0]]), _coal_bvh(meshes[links[1]])
    F = dh_frames(robot, np.atleast_2d(q))
    T24 = inv(F[:, links[0]]) @ F[:, links[1]]
    eye = coal.Transform3s(np.eye(3), np.zeros(3))
    out = np.empty(len(T24))
    for k, T in enumerate(T24):
        tf = coal.Transform3s(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))
        d = coal.distance(g2, eye, g4, tf, coal.DistanceRequest(), coal.DistanceResult())
        hit = coal.collide(g2, eye, g4, tf, coal.CollisionRequest(), coal.CollisionResult()) > 0
        out[k] = 0.0 if hit or d <= 0 else d
    return out


@dataclasses.dataclass
class _Job:  # what clearances() reads
    robot: RobotModel
    tool: Tool
    cell: Cell


def body_distance(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """The smallest distance [mm] over the checked body pairs of links 2 and 4 (the kernel)."""
    sub = dataclasses.replace(robot, bodies=tuple(b for b in robot.bodies if b.link in LINKS),
                              collision_exclude=tuple(p for p in robot.collision_exclude
                                                      if tuple(sorted(p)) != LINKS))
    return clearances(_Job(sub, Tool(np.eye(4)), Cell(np.eye(4))), np.atleast_2d(q), 0.0)[0]


def random_postures(robot: RobotModel, n: int, seed: int) -> np.ndarray:
    """Serial joints, uniform in the limits' box in their convention (controller: q3 + q2)."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(robot.limits_rad[:, 0], robot.limits_rad[:, 1], (n, 6))
    q = robot.to_serial(v) if robot.limits_convention == "controller" else v
    assert within_limits(robot, q).all()
    return q


def grid_postures(robot: RobotModel, step_q3_deg: float = 0.5, step_q4_deg: float = 5.0) -> np.ndarray:
    """A (q3, q4) grid over q4 in [-180, 180) and every serial q3 some in-limit q2 allows."""
    lo, hi = np.rad2deg(robot.limits_rad[2])
    if robot.limits_convention == "controller":  # q3 = controller q3 - q2
        lo, hi = lo - np.rad2deg(robot.limits_rad[1, 1]), hi - np.rad2deg(robot.limits_rad[1, 0])
    q3, q4 = np.meshgrid(np.arange(lo, hi + 1e-9, step_q3_deg), np.arange(-180.0, 180.0, step_q4_deg))
    q = np.zeros((q3.size, 6))
    q[:, 2], q[:, 3] = np.deg2rad(q3.ravel()), np.deg2rad(q4.ravel())
    if robot.limits_convention == "controller":  # a q2 that keeps q2 + q3 within the limits
        (lo2, hi2), (lo3, hi3) = robot.limits_rad[1], robot.limits_rad[2]
        q[:, 1] = 0.5 * (np.maximum(lo2, lo3 - q[:, 2]) + np.minimum(hi2, hi3 - q[:, 2]))
    return q[within_limits(robot, q)]


def _summary(label: str, dm: np.ndarray, db: np.ndarray) -> None:
    near, far = dm < CLEARANCE_MM, dm > FAR_MM
    missed = near & (db >= CLEARANCE_MM)
    band = ~near & ~far
    print(f"  {label}: {dm.size} postures; meshes closer than {CLEARANCE_MM:g} mm: {near.sum()} "
          f"({100 * near.mean():.1f} %), not flagged by the bodies: {missed.sum()}"
          + (f" (mesh distance down to {dm[missed].min():.1f} mm)" if missed.any() else ""))
    print(f"    meshes > {FAR_MM:g} mm apart: {far.sum()}, flagged {np.sum(far & (db < CLEARANCE_MM))} "
          f"({100 * np.mean(db[far] < CLEARANCE_MM):.2f} %); {CLEARANCE_MM:g}-{FAR_MM:g} mm: {band.sum()}, "
          f"flagged {np.sum(band & (db < CLEARANCE_MM))}")
    sel = dm > 0
    print(f"    bodies minus meshes where apart: median {np.median(db[sel] - dm[sel]):.1f} mm, "
          f"most {np.min(db[sel] - dm[sel]):.1f} mm, least {np.max(db[sel] - dm[sel]):.2f} mm "
          "(<= 0: the bodies enclose the meshes)")


def measure(name: str, robot: RobotModel, meshes: list[trimesh.Trimesh], n: int) -> None:
    for label, q in (("random in-limit postures", random_postures(robot, n, 1)),
                     ("(q3, q4) grid, 0.5 x 5 deg", grid_postures(robot))):
        _summary(label, mesh_distance(meshes, robot, q), body_distance(robot, q))


def paper_case_1(robot: RobotModel, meshes: list[trimesh.Trimesh]) -> None:
    """The paper preset's case 1 (shared alpha) with the collision check off and on: the optimum,
    and per link pair the meshes' smallest distance over its 62 postures (every pair of links at
    least two apart; the robot file's exclusions marked)."""
    from millpose.config import load_preset
    from millpose.optimize.solve import Settings, optimize

    job, search = load_preset("paper")
    for on in (False, True):
        r = optimize(job.replace(collision_check=on), search, Settings())
        q = r.evaluation.q
        print(f"  collision_check {on}: F {r.solution.objective_mm:.4f} mm, alpha "
              f"{np.rad2deg(r.alpha[0]):.2f} deg, rail {r.solution.rail_mm:.1f} mm; serial q3 "
              f"{np.rad2deg(q[:, 2]).min():.1f}..{np.rad2deg(q[:, 2]).max():.1f} deg")
        for i in range(7):
            for j in range(i + 2, 7):
                d = mesh_distance(meshes, robot, q, (i, j))
                excluded = " (excluded)" if (i, j) in robot.collision_exclude else ""
                if d.min() < 100.0:
                    print(f"    meshes {i}-{j}{excluded}: min {d.min():.1f} mm, {np.sum(d < CLEARANCE_MM)} "
                          f"of {d.size} points closer than {CLEARANCE_MM:g} mm")


# -- shipped test data ----------------------------------------------------------------------------

def _depth_inside(bodies: list[Body], p: np.ndarray) -> np.ndarray:
    """How deep each point lies inside the union of the convex bodies [mm] (< 0: outside all)."""
    best = np.full(len(p), -np.inf)
    for b in bodies:
        eq = ConvexHull(b.hull_vertices_mm).equations
        best = np.maximum(best, -(p @ eq[:, :3].T + eq[:, 3]).max(axis=1))
    return best


def write_samples(name: str, robot: RobotModel, meshes: list[trimesh.Trimesh]) -> Path:
    """Links 2 and 4 of tests/data/robot_mesh_samples/<robot>.csv: the 250 vertices nearest the
    surface of the link's polytopes plus 50 at random (the other links' rows are kept)."""
    path = ROOT / "tests" / "data" / "robot_mesh_samples" / f"{name}.csv"
    head = path.read_text().splitlines()[:3]
    rows = np.loadtxt(path, delimiter=",", skiprows=3)
    rng = np.random.default_rng(24)
    keep = [rows[~np.isin(rows[:, 0], LINKS)]]
    for link in LINKS:
        v = np.asarray(meshes[link].vertices)
        depth = _depth_inside([b for b in robot.bodies if b.link == link], v)
        order = np.argsort(depth)
        pick = np.r_[order[:250], rng.choice(order[250:], 50, replace=False)]
        keep.append(np.c_[np.full(300, link), v[pick]])
    out = np.concatenate(keep)
    out = out[np.argsort(out[:, 0], kind="stable")]
    head[1] = ("# per link the 250 vertices nearest the surface of its bodies (capsules; links 2 and 4: "
               "polytopes, benchmarks/robot_meshes.py) plus 50 at random (derived data, see the robot file).")
    body = "\n".join(f"{int(r[0])},{r[1]:.6f},{r[2]:.6f},{r[3]:.6f}" for r in out)
    path.write_text("\n".join(head) + "\n" + body + "\n")
    return path


def write_table(name: str, robot: RobotModel, meshes: list[trimesh.Trimesh]) -> Path:
    """tests/data/elbow_mesh_distances/<robot>.csv: 500 random in-limit postures and 100 more
    where the meshes are 0-60 mm apart, with the coal distance of the link-2 and link-4 meshes."""
    q = random_postures(robot, 500, 7)
    pool = random_postures(robot, 20000, 8)
    dpool = mesh_distance(meshes, robot, pool)
    band = np.flatnonzero((dpool > 0) & (dpool < 60.0))
    extra = pool[np.random.default_rng(9).choice(band, 100, replace=False)]
    q = np.deg2rad(np.round(np.rad2deg(np.concatenate([q, extra])), 4))  # as written
    d = mesh_distance(meshes, robot, q)
    path = ROOT / "tests" / "data" / "elbow_mesh_distances" / f"{name}.csv"
    path.parent.mkdir(exist_ok=True)
    head = (f"# Distance between the collision meshes of links 2 and 4 of {name} ({SOURCES[name]['cite']}), "
            "coal 3 BVH distance, 0 = intersecting, at serial joint angles: 500 random postures uniform in "
            "the limits' box, 100 more drawn where the meshes are 0-60 mm apart. Made by "
            "benchmarks/robot_meshes.py table.\nq1_deg,q2_deg,q3_deg,q4_deg,q5_deg,q6_deg,mesh_distance_mm")
    body = "\n".join(",".join(f"{x:.4f}" for x in np.rad2deg(row)) + f",{dk:.3f}" for row, dk in zip(q, d,
                                                                                            strict=True))
    path.write_text(head + "\n" + body + "\n")
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("fit", "measure", "paper", "samples", "table"))
    ap.add_argument("robot", choices=sorted(SOURCES))
    ap.add_argument("--git", type=Path, required=True,
                    help="a clone of the robot's ROS-Industrial repository")
    ap.add_argument("--n", type=int, default=5000, help="random postures for `measure`")
    args = ap.parse_args()
    robot = load_robot(args.robot)
    meshes = placed_meshes(args.robot, robot, args.git)
    if args.what in ("fit", "samples", "table", "paper") and not SOURCES[args.robot]["pieces"]:
        raise SystemExit(f"{args.robot}: its bodies are capsules; only `measure` applies")
    if args.what == "fit":
        print(toml_of(fit(args.robot, meshes)))
    elif args.what == "measure":
        print(args.robot)
        measure(args.robot, robot, meshes, args.n)
    elif args.what == "paper":
        print(args.robot, "(the paper preset's robot)")
        paper_case_1(robot, meshes)
    elif args.what == "samples":
        print(write_samples(args.robot, robot, meshes))
    else:
        print(write_table(args.robot, robot, meshes))


if __name__ == "__main__":
    main()
