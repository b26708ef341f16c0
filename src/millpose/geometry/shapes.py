"""Collision bodies as data: :class:`Body`, and the file syntax of one body, both ways.

A body is a convex shape placed in a frame (``T_frame_body``), all lengths in mm:

* ``capsule``: the segment ``points_mm[0] -> points_mm[1]`` (in the frame) swept by ``radius_mm``;
  file keys ``from_mm = [x, y, z]``, ``to_mm = [x, y, z]``, ``radius_mm``;
* ``box``: centred on the body frame, edge lengths ``size_mm = [lx, ly, lz]`` along its axes;
  file key ``box_mm``;
* ``cylinder``: centred on the body frame, axis along its z; file key ``cylinder_mm = [radius,
  length]`` (a tool body may write ``radius_mm`` and ``length_mm`` instead);
* ``mesh``: a triangle mesh in the body frame, ``vertices_mm (k, 3)``, ``faces (f, 3)``; file key
  ``mesh = "file.stl"`` (STL, OBJ or PLY, read with trimesh, in mm, relative to the job file), or
  the resolved ``mesh_vertices_mm`` and ``mesh_faces`` that a result document writes.

Box, cylinder and mesh bodies are placed by ``xyz_mm`` and ``rpy_deg`` (``R = Rz(yaw) Ry(pitch)
Rx(roll)``, as every pose of a job file) or ``matrix_mm``; a capsule carries its pose in its end
points. Documents write ``matrix_mm``, which reads back bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from millpose.exceptions import InputError
from millpose.fileio import Table, clip
from millpose.transforms import check_transform, make_T

__all__ = ["Body", "SHAPES", "body_from_table", "body_to_document", "SHAPE_KEYS", "POSE_KEYS",
           "load_mesh"]

SHAPES = ("capsule", "box", "cylinder", "mesh")
POSE_KEYS = {"xyz_mm", "rpy_deg", "matrix_mm"}
SHAPE_KEYS = {"from_mm", "to_mm", "radius_mm", "length_mm", "box_mm", "cylinder_mm", "mesh",
              "mesh_vertices_mm", "mesh_faces"}
_MAX_MESH_VERTICES = 200_000


@dataclasses.dataclass(frozen=True)
class Body:
    """One convex collision body (a mesh is checked through its convex hull).

    Attributes
    ----------
    name : str
    shape : {"capsule", "box", "cylinder", "mesh"}
    T_frame_body : ndarray, shape (4, 4)
        Pose of the body in its frame [mm] (identity for a capsule).
    points_mm : ndarray, shape (2, 3)
        A capsule's segment end points in its frame [mm].
    radius_mm, length_mm : float
        Capsule and cylinder radius; cylinder length [mm].
    size_mm : ndarray, shape (3,)
        Box edge lengths [mm].
    vertices_mm : ndarray, shape (k, 3); faces : ndarray of int, shape (f, 3)
        A mesh, in the body frame [mm].
    cutter : bool
        A tool body that cuts (the engaged cutter): not checked against the workpiece.
    link : int
        The robot link a robot body belongs to: 0 the base, 1..6 the DH frames (-1: none).
    frame : str
        An obstacle's frame, ``"work"`` or ``"global"`` (empty for other bodies).
    """

    name: str
    shape: str
    T_frame_body: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    points_mm: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((2, 3)))
    radius_mm: float = 0.0
    length_mm: float = 0.0
    size_mm: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    vertices_mm: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    faces: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    cutter: bool = False
    link: int = -1
    frame: str = ""  # an obstacle's frame: "work" or "global"

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"`shape` must be one of {SHAPES}, got {self.shape!r}")
        if self.frame not in ("", "work", "global"):
            raise ValueError(f"`frame` must be 'work' or 'global', got {self.frame!r}")
        T = check_transform(self.T_frame_body, "T_frame_body").copy()
        T.setflags(write=False)
        object.__setattr__(self, "T_frame_body", T)
        for key, shape in (("points_mm", (2, 3)), ("size_mm", (3,)), ("vertices_mm", (None, 3))):
            a = np.array(getattr(self, key), dtype=float)
            if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape,
                                                                                    strict=True)):
                raise ValueError(f"Expected `{key}` to have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"`{key}` must hold finite numbers")
            a.setflags(write=False)
            object.__setattr__(self, key, a)
        f = np.array(self.faces, dtype=np.int64).reshape(-1, 3)
        f.setflags(write=False)
        object.__setattr__(self, "faces", f)
        self._check_dimensions()

    def _check_dimensions(self) -> None:
        r, length = self.radius_mm, self.length_mm
        if self.shape in ("capsule", "cylinder") and not (np.isfinite(r) and r > 0):
            raise ValueError(f"body {self.name!r}: the radius must be > 0 mm, got {r:g}")
        if self.shape == "cylinder" and not (np.isfinite(length) and length > 0):
            raise ValueError(f"body {self.name!r}: the length must be > 0 mm, got {length:g}")
        if self.shape == "box" and not np.all(self.size_mm > 0):
            raise ValueError(f"body {self.name!r}: `box_mm` must be 3 lengths > 0 mm, got "
                             f"{self.size_mm.tolist()}")
        if self.shape == "mesh":
            v, f = self.vertices_mm, self.faces
            if v.shape[0] < 4 or f.shape[0] < 1 or f.min() < 0 or f.max() >= v.shape[0]:
                raise ValueError(f"body {self.name!r}: a mesh needs at least 4 vertices and faces "
                                 "that index them")
            if np.linalg.matrix_rank(v - v.mean(axis=0), tol=1e-6) < 3:
                raise ValueError(f"body {self.name!r}: the mesh is flat (its vertices span no volume)")

    @functools.cached_property
    def hull_vertices_mm(self) -> np.ndarray:
        """The vertices of the convex hull of a mesh, in the body frame [mm] ``(k, 3)``."""
        import trimesh

        return np.asarray(trimesh.convex.convex_hull(self.vertices_mm).vertices, dtype=float)

    @functools.cached_property
    def enclosing_capsule_mm(self) -> tuple[np.ndarray, float]:
        """A capsule that contains a mesh's hull, in the body frame: end points ``(2, 3)`` [mm] and
        radius [mm]; the kernel's broad phase tests it before the exact (GJK) distance.

        The segment lies on the hull vertices' principal axis; for each of 40 radii from the
        largest distance to that axis upwards, the shortest segment that keeps every vertex within
        the radius (a vertex at axial t and distance rho needs a segment point in
        t +- sqrt(r^2 - rho^2)); the one of least volume.
        """
        if self.shape != "mesh":
            raise ValueError(f"body {self.name!r}: only a mesh body has an enclosing capsule")
        v = self.hull_vertices_mm
        c = v.mean(axis=0)
        axis = np.linalg.svd(v - c)[2][0]
        t = (v - c) @ axis
        rho = np.linalg.norm(v - c - t[:, None] * axis, axis=1)
        best: tuple[float, float, float, float] | None = None
        for r in np.linspace(rho.max(), rho.max() + 0.5 * (np.ptp(t) + 1.0), 40):
            s = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
            a, b = sorted((float(np.min(t + s)), float(np.max(t - s))))
            volume = np.pi * r * r * (b - a) + 4.0 / 3.0 * np.pi * r ** 3
            if best is None or volume < best[0]:
                best = (volume, a, b, float(r))
        assert best is not None
        _, a, b, r = best
        return np.stack([c + a * axis, c + b * axis]), r * (1.0 + 1e-9) + 1e-6  # rounding margin

    def local_extent(self) -> tuple[np.ndarray, float]:
        """A bounding sphere in the body's frame (the frame the body is placed in): centre, radius."""
        if self.shape == "capsule":
            a, b = self.points_mm
            return 0.5 * (a + b), 0.5 * float(np.linalg.norm(b - a)) + self.radius_mm
        if self.shape == "box":
            pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) \
                * 0.5 * self.size_mm
        elif self.shape == "cylinder":
            return self.T_frame_body[:3, 3].copy(), float(np.hypot(self.radius_mm, 0.5 * self.length_mm))
        else:
            pts = self.vertices_mm
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c_body = 0.5 * (lo + hi)
        radius = float(np.linalg.norm(pts - c_body, axis=1).max())
        return self.T_frame_body[:3, :3] @ c_body + self.T_frame_body[:3, 3], radius


def load_mesh(path: Path, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [mm] and faces of a mesh file (STL, OBJ, PLY); a bad file is one InputError."""
    import trimesh

    if path.suffix.lower() not in (".stl", ".obj", ".ply"):
        raise InputError(f"{where}: `mesh` must be an .stl, .obj or .ply file, got {clip(path.name, 80)}")
    if not path.is_file():
        raise InputError(f"{where}: mesh file {clip(str(path), 120)} not found")
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        raise InputError(f"{where}: cannot read mesh {clip(path.name, 80)} ({clip(str(exc), 80)})") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if v.shape[0] < 4 or f.shape[0] < 1 or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: mesh {clip(path.name, 80)} holds no usable triangles")
    if v.shape[0] > _MAX_MESH_VERTICES:
        raise InputError(f"{where}: mesh {clip(path.name, 80)} has {v.shape[0]} vertices (at most "
                         f"{_MAX_MESH_VERTICES}; simplify it)")
    return v, f


def _pose(t: Table) -> np.ndarray:
    if t.has("matrix_mm"):
        if t.has("xyz_mm") or t.has("rpy_deg"):
            raise InputError(f"{t.where}: give either `matrix_mm` or `xyz_mm`/`rpy_deg`")
        try:
            return check_transform(t.array("matrix_mm", (4, 4)), "matrix_mm")
        except ValueError:
            raise InputError(f"{t.where}: `matrix_mm` is not a rigid transform") from None
    xyz = t.vector("xyz_mm", 3, default=[0.0, 0.0, 0.0])
    rpy = t.vector("rpy_deg", 3, default=[0.0, 0.0, 0.0])
    return make_T(Rotation.from_euler("xyz", rpy, degrees=True).as_matrix(), xyz)


def _shape_of(t: Table, tool: bool) -> str:
    given = [k for k in ("from_mm", "box_mm", "cylinder_mm", "mesh", "mesh_vertices_mm")
             if t.has(k)]
    if tool and t.has("length_mm"):
        given.append("length_mm")
    if len(given) != 1:
        want = ("from_mm/to_mm/radius_mm (capsule), box_mm, cylinder_mm"
                + (", radius_mm/length_mm (cylinder)" if tool else "") + " or mesh")
        raise InputError(f"{t.where}: give one shape: {want}"
                         + (f" (got {', '.join(given)})" if given else ""))
    return {"from_mm": "capsule", "box_mm": "box", "cylinder_mm": "cylinder", "length_mm": "cylinder",
            "mesh": "mesh", "mesh_vertices_mm": "mesh"}[given[0]]


def body_from_table(t: Table, *, base_dir: Path | None, default_name: str, tool: bool = False,
                    link: int = -1, cutter: bool = False) -> Body:
    """A body from its table (the keys of :data:`SHAPE_KEYS` and :data:`POSE_KEYS`)."""
    shape = _shape_of(t, tool)
    name = t.string("name", default_name)
    fields: dict = dict(name=name, shape=shape, link=link, cutter=cutter)
    if shape == "capsule":
        if any(t.has(k) for k in POSE_KEYS):
            raise InputError(f"{t.where}: a capsule is placed by `from_mm` and `to_mm`, not by a pose")
        fields.update(points_mm=np.stack([t.vector("from_mm", 3), t.vector("to_mm", 3)]),
                      radius_mm=t.number("radius_mm"))
    else:
        fields["T_frame_body"] = _pose(t)
        if shape == "box":
            fields["size_mm"] = t.vector("box_mm", 3)
        elif shape == "cylinder" and t.has("cylinder_mm"):
            r, length = t.vector("cylinder_mm", 2)
            fields.update(radius_mm=float(r), length_mm=float(length))
        elif shape == "cylinder":
            fields.update(radius_mm=t.number("radius_mm"), length_mm=t.number("length_mm"))
        elif t.has("mesh"):
            if base_dir is None:
                raise InputError(f"{t.where}: a mesh file needs the job file's folder")
            v, f = load_mesh(base_dir / t.string("mesh"), t.where)
            fields.update(vertices_mm=v, faces=f)
        else:
            f = t.array("mesh_faces", (None, 3))
            if not np.all(f == np.round(f)):
                raise InputError(f"{t.where}: `mesh_faces` must hold integers")
            fields.update(vertices_mm=t.array("mesh_vertices_mm", (None, 3)), faces=f.astype(np.int64))
    return t.wrap(lambda: Body(**fields))


def body_to_document(body: Body) -> dict:
    """The body's table: :func:`body_from_table` reads it back exactly (a mesh inline)."""
    out: dict = {"name": body.name}
    if body.shape == "capsule":
        out.update(from_mm=body.points_mm[0].tolist(), to_mm=body.points_mm[1].tolist(),
                   radius_mm=float(body.radius_mm))
        return out
    out["matrix_mm"] = body.T_frame_body.tolist()  # exact, where rpy would round
    if body.shape == "box":
        out["box_mm"] = body.size_mm.tolist()
    elif body.shape == "cylinder":
        out["cylinder_mm"] = [float(body.radius_mm), float(body.length_mm)]
    else:
        out.update(mesh_vertices_mm=body.vertices_mm.tolist(), mesh_faces=body.faces.tolist())
    return out
