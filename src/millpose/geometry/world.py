"""The collision world of a job: every body, the pairs checked, and the queries on postures.

Bodies and their frames:

* **robot**: the robot file's ``[[body]]`` tables, each on one link (0 = the base frame,
  1..6 = the DH frames of the robot file), and the rail carriage (``[cell.carriage]``, a box in
  the base frame; it counts as link 0);
* **tool**: ``[[tool.body]]`` in the tool frame; those with ``cutter = true`` are the engaged cutter;
* **obstacles**: ``[[obstacle]]`` in the work or the global frame;
* **workpiece**: ``[workpiece]`` in the work frame;
* **floor**: the half space below global z = ``[cell] floor_z_mm`` (none unless given).

Pairs checked (built once per job, :func:`build_world`):

* every robot body against every obstacle and the workpiece; against the floor only links 2..6
  (the base, link 1 and the carriage stand on it);
* every tool body against the obstacles and the floor; the tool bodies that are not the cutter
  against the workpiece (the engaged cutter touches the part by design);
* self-collision: robot bodies of links at least two apart (link i against link i + 2 and beyond),
  except the pairs the robot file lists in ``collision_exclude`` (bodies joined through a short
  link, which touch in every posture, e.g. the forearm and the flange at the wrist centre); tool
  bodies against links 0..3 (links 4..6 carry the spindle bracket and touch it).

Not checked: obstacles against each other or the workpiece (they do not move), bodies of one
link, adjacent links (they meet at their joint), the tool against links 4..6.

A pair collides when its distance is below the clearance (``[constraints]
collision_clearance_mm``, default 10 mm). Distances are exact for the shapes as modelled
(:mod:`millpose.geometry.kernels`); a mesh is modelled by its convex hull, which is conservative
(a posture clear of the hull is clear of the mesh; the hull may report a collision the mesh would
not).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from millpose.geometry import kernels as GK
from millpose.geometry.shapes import Body
from millpose.robot.kernels import fk_frames as _fk_frames_kernel
from millpose.robot.kinematics import chain
from millpose.transforms import frame_along, inv, translation

__all__ = ["CollisionWorld", "build_world", "kernel_bodies", "clearances", "posed_bodies",
           "PosedBody", "GROUPS"]

GROUPS = ("robot", "carriage", "tool", "obstacle", "workpiece", "floor")
#: Tool bodies are checked against the links up to this one (4..6 carry the bracket).
TOOL_SELF_LAST_LINK = 3
_FLOOR_SIZE_MM = 1e6  # half size of the floor as drawn; the check uses the exact half space


@dataclasses.dataclass(frozen=True)
class CollisionWorld:
    """All bodies of a job with their group and parent, and the pairs checked.

    ``bodies[k]`` belongs to ``groups[k]`` (see :data:`GROUPS`); ``pairs (P, 2)`` indexes them.
    The floor is a half space, not a :class:`Body`: ``floor_z_mm`` (None: no floor).
    """

    bodies: tuple[Body, ...]
    groups: tuple[str, ...]
    pairs: np.ndarray
    floor_z_mm: float | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies) + (("floor",) if self.floor_z_mm is not None else ())

    @property
    def n_pairs(self) -> int:
        return int(self.pairs.shape[0])

    def pair_names(self, k: int) -> tuple[str, str]:
        """The names of the two bodies of pair ``k``."""
        names = self.names
        i, j = self.pairs[k]
        return names[int(i)], names[int(j)]


def _link(world_groups: list[str], bodies: list[Body], k: int) -> int:
    return 0 if world_groups[k] == "carriage" else bodies[k].link


def _pairs(bodies: list[Body], groups: list[str], has_floor: bool,
           exclude: set[tuple[int, int]]) -> np.ndarray:  # noqa: C901 (the pair rules, in one place)
    m = len(bodies)
    floor = m if has_floor else -1
    robot = [k for k in range(m) if groups[k] in ("robot", "carriage")]
    tool = [k for k in range(m) if groups[k] == "tool"]
    obstacles = [k for k in range(m) if groups[k] == "obstacle"]
    work = [k for k in range(m) if groups[k] == "workpiece"]
    out: list[tuple[int, int]] = []
    for r in robot:
        out += [(r, o) for o in obstacles + work]
        if has_floor and _link(groups, bodies, r) >= 2:
            out.append((r, floor))
    for t in tool:
        out += [(t, o) for o in obstacles]
        if has_floor:
            out.append((t, floor))
        if not bodies[t].cutter:
            out += [(t, w) for w in work]
    for a_i, a in enumerate(robot):
        for b in robot[a_i + 1:]:
            la, lb = sorted((_link(groups, bodies, a), _link(groups, bodies, b)))
            if lb - la >= 2 and (la, lb) not in exclude:
                out.append((a, b))
    for t in tool:
        out += [(t, r) for r in robot if _link(groups, bodies, r) <= TOOL_SELF_LAST_LINK]
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def build_world(robot, tool, cell) -> CollisionWorld:
    """The collision world of a robot (:class:`~millpose.robot.model.RobotModel`), a tool
    (:class:`~millpose.cell.Tool`) and a cell (:class:`~millpose.cell.Cell`)."""
    bodies: list[Body] = list(robot.bodies)
    groups = ["robot"] * len(bodies)
    if cell.carriage is not None:
        bodies.append(cell.carriage)
        groups.append("carriage")
    for group, items in (("tool", tool.bodies), ("obstacle", cell.obstacles)):
        bodies += list(items)
        groups += [group] * len(items)
    if cell.workpiece is not None:
        bodies.append(cell.workpiece)
        groups.append("workpiece")
    exclude = {tuple(sorted(p)) for p in robot.collision_exclude}
    pairs = _pairs(bodies, groups, cell.floor_z_mm is not None, exclude)  # type: ignore[arg-type]
    key = _group_keys(bodies, groups)
    order = np.lexsort((key[pairs[:, 1]], key[pairs[:, 0]])) if pairs.size else np.zeros(0, dtype=np.int64)
    return CollisionWorld(tuple(bodies), tuple(groups), np.ascontiguousarray(pairs[order]), cell.floor_z_mm)


#: A robot link's bodies form broad-phase groups of at most this many (neighbours along the link).
GROUP_SIZE = 3


def _group_keys(bodies, groups) -> np.ndarray:
    """The kernel's broad-phase group of each body (and of the floor, index ``len(bodies)``).

    A group shares one parent frame: a robot link's bodies, in runs of at most
    :data:`GROUP_SIZE` along the link's main direction (the carriage alone, on the base), the tool
    bodies, each fixed body (and the floor) alone.
    """
    m = len(bodies)
    key = 512 + np.arange(m + 1, dtype=np.int64)
    for link in range(7):
        members = [k for k, (b, g) in enumerate(zip(bodies, groups, strict=True))
                   if g == "robot" and b.link == link]
        if not members:
            continue
        c = np.array([bodies[k].local_extent()[0] for k in members])
        axis = np.linalg.svd(c - c.mean(axis=0))[2][0] if len(members) > 1 else np.zeros(3)
        order = np.argsort((c - c.mean(axis=0)) @ axis, kind="stable")
        for rank, k in enumerate(order):
            key[members[k]] = 64 * link + rank // GROUP_SIZE
    for k, g in enumerate(groups):
        if g == "carriage":
            key[k] = 63
        elif g == "tool":
            key[k] = 64 * GK.PARENT_TOOL
    return key


def _blocks(world: CollisionWorld, sphere: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gbody, gsphere, blocks of :class:`~millpose.geometry.kernels.BodyArrays` (see there)."""
    key = _group_keys(world.bodies, world.groups)[:sphere.shape[0]]  # the floor: a row when present
    uniq, gid = np.unique(key, return_inverse=True)
    gbody = np.array([int(np.flatnonzero(gid == g)[0]) for g in range(uniq.size)], dtype=np.int64)
    gsphere = np.zeros((uniq.size, 4))
    for g in range(uniq.size):
        s = sphere[gid == g]
        lo, hi = (s[:, :3] - s[:, 3:]).min(axis=0), (s[:, :3] + s[:, 3:]).max(axis=0)
        c = 0.5 * (lo + hi)
        gsphere[g, :3], gsphere[g, 3] = c, float((np.linalg.norm(s[:, :3] - c, axis=1) + s[:, 3]).max())
    pg = gid[world.pairs] if world.n_pairs else np.zeros((0, 2), dtype=np.int64)
    starts = [k for k in range(world.n_pairs) if k == 0 or tuple(pg[k]) != tuple(pg[k - 1])]
    stops = starts[1:] + [world.n_pairs] if starts else []
    blocks = np.array([(a, b, pg[a, 0], pg[a, 1]) for a, b in zip(starts, stops, strict=True)],
                      dtype=np.int64).reshape(-1, 4)
    return gbody, gsphere, blocks


_KIND = {"capsule": GK.KIND_CAPSULE, "box": GK.KIND_BOX, "cylinder": GK.KIND_CYLINDER,
         "mesh": GK.KIND_CONVEX}


def _parent(group: str, body: Body) -> int:
    if group in ("robot",):
        return int(body.link)
    if group == "carriage":
        return GK.PARENT_BASE
    if group == "tool":
        return GK.PARENT_TOOL
    return GK.PARENT_FIXED


class _Static(NamedTuple):
    """The rail-independent part of :class:`~millpose.geometry.kernels.BodyArrays`."""

    kind: np.ndarray
    parent: np.ndarray
    T_pb: np.ndarray
    prm: np.ndarray
    vstart: np.ndarray
    vcount: np.ndarray
    verts: np.ndarray
    sphere: np.ndarray
    gbody: np.ndarray
    gsphere: np.ndarray
    blocks: np.ndarray
    T_ref_fixed: np.ndarray  # (m, 4, 4) a fixed body's pose in its frame (work, global; floor)
    in_global: np.ndarray  # (m,) bool: that frame is the global one


def _static(world: CollisionWorld) -> _Static:
    """The world's flat arrays that do not depend on the rail (cached on the world: a search
    builds the kernel's arrays thousands of times)."""
    cached = world.__dict__.get("_static")
    if cached is not None:
        return cached
    bodies, groups = world.bodies, world.groups
    m = len(bodies) + (world.floor_z_mm is not None)
    kind = np.empty(m, dtype=np.int64)
    parent = np.empty(m, dtype=np.int64)
    T_pb = np.tile(np.eye(4), (m, 1, 1))
    T_ref = np.tile(np.eye(4), (m, 1, 1))
    in_global = np.zeros(m, dtype=bool)
    prm = np.zeros((m, 8))
    vstart, vcount = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    sphere = np.zeros((m, 4))
    verts: list[np.ndarray] = []
    nv = 0
    for k, (b, g) in enumerate(zip(bodies, groups, strict=True)):
        kind[k], parent[k] = _KIND[b.shape], _parent(g, b)
        if b.shape == "capsule":
            prm[k, :6] = b.points_mm.ravel()
            prm[k, 6] = b.radius_mm
        else:
            T_pb[k] = b.T_frame_body
            if b.shape == "box":
                prm[k, :3] = 0.5 * b.size_mm
            elif b.shape == "cylinder":
                prm[k, :2] = b.radius_mm, 0.5 * b.length_mm
            else:
                hull = b.hull_vertices_mm
                ends, r = b.enclosing_capsule_mm  # the broad phase's test before GJK
                prm[k, :6], prm[k, 6] = ends.ravel(), r
                vstart[k], vcount[k] = nv, hull.shape[0]
                verts.append(hull)
                nv += hull.shape[0]
        centre, radius = b.local_extent()
        sphere[k, :3], sphere[k, 3] = centre, radius
        if parent[k] == GK.PARENT_FIXED:
            T_ref[k], in_global[k] = T_pb[k], b.frame == "global"
            sphere[k, :3] = T_pb[k][:3, :3].T @ (centre - T_pb[k][:3, 3])  # in the body frame
            T_pb[k] = np.eye(4)  # T_base_fixed holds the whole pose
    if world.floor_z_mm is not None:
        k = m - 1
        kind[k], parent[k] = GK.KIND_PLANE, GK.PARENT_FIXED
        T_ref[k], in_global[k] = translation(np.array([0.0, 0.0, world.floor_z_mm])), True
    gbody, gsphere, blocks = _blocks(world, sphere)
    out = _Static(kind, parent, np.ascontiguousarray(T_pb), prm, vstart, vcount,
                  np.ascontiguousarray(np.concatenate(verts) if verts else np.zeros((0, 3))),
                  sphere, gbody, gsphere, blocks, T_ref, in_global)
    world.__dict__["_static"] = out  # frozen dataclass: a cache, not a field
    return out


def kernel_bodies(world: CollisionWorld, cell, T_flange_tool: np.ndarray, rails_mm: np.ndarray
                  ) -> GK.BodyArrays:
    """The world as the kernel's flat arrays at the rail values ``rails_mm (nL,)`` [mm]."""
    rails_mm = np.atleast_1d(np.asarray(rails_mm, dtype=float))
    st = _static(world)
    fixed = st.parent == GK.PARENT_FIXED
    T_fixed = np.tile(np.eye(4), (rails_mm.size, st.kind.size, 1, 1))
    if fixed.any():
        T_base_work = cell.T_base_work(rails_mm)  # (nL, 4, 4)
        T_base_global = inv(cell.T_global_base(rails_mm))
        ref = np.where(st.in_global[None, :, None, None], T_base_global[:, None], T_base_work[:, None])
        T_fixed[:, fixed] = ref[:, fixed] @ st.T_ref_fixed[fixed][None]
    return GK.BodyArrays(kind=st.kind, parent=st.parent, T_parent_body=st.T_pb,
                         prm=st.prm, vstart=st.vstart, vcount=st.vcount, verts=st.verts,
                         sphere=st.sphere, pairs=np.ascontiguousarray(world.pairs),
                         T_flange_tool=np.ascontiguousarray(T_flange_tool, dtype=float),
                         T_base_fixed=np.ascontiguousarray(T_fixed), gbody=st.gbody,
                         gsphere=st.gsphere, blocks=st.blocks)


# -- queries on postures ---------------------------------------------------------------

from numba import njit, prange  # noqa: E402  (the compiled batch below)


@njit(cache=True, parallel=True)
def _clearance_batch(bodies, robot_chain, q, lidx, cap, out_d, out_k):
    m = q.shape[0]
    for p in prange(m):
        frames = np.empty((6, 4, 4))
        sc = GK.posture_scratch(bodies)
        _fk_frames_kernel(robot_chain, q[p], frames)
        d, k = GK.posture_clearance(bodies, frames, lidx[p], sc, cap)
        out_d[p], out_k[p] = d, k


#: Pairs farther apart than this are not measured exactly by :func:`clearances` [mm].
CLEARANCE_CAP_MM = 1e4


def clearances(job: Any, q, rail_mm, *, world: CollisionWorld | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """The smallest distance over the checked pairs at each posture, and which pair.

    Parameters
    ----------
    job : millpose.job.Job
    q : array_like, shape (m, 6)
        Serial joints [rad] (nominal model).
    rail_mm : array_like, broadcastable to (m,)
        Rail position of each posture [mm].

    Returns
    -------
    min_clearance_mm : ndarray, shape (m,)
        Smallest distance [mm] (<= 0: in contact); ``inf`` when the world has no pair, and
        :data:`CLEARANCE_CAP_MM` when every pair is farther apart than that.
    pair : ndarray of int, shape (m,)
        Index into ``world.pairs`` (names: ``world.pair_names(k)``); -1 where none.
    """
    world = build_world(job.robot, job.tool, job.cell) if world is None else world
    q = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
    m = q.shape[0]
    rails = np.broadcast_to(np.asarray(rail_mm, dtype=float), (m,))
    if world.n_pairs == 0:
        return np.full(m, np.inf), np.full(m, -1, dtype=np.int64)
    values, lidx = np.unique(rails, return_inverse=True)
    bodies = kernel_bodies(world, job.cell, job.tool.T_flange_tool, values)
    out_d, out_k = np.empty(m), np.empty(m, dtype=np.int64)
    _clearance_batch(bodies, chain(job.robot), q, lidx.astype(np.int64).ravel(), CLEARANCE_CAP_MM,
                     out_d, out_k)
    return out_d, out_k


class PosedBody(NamedTuple):
    """One body at one or more postures, in the global frame (for drawing).

    ``kind`` is ``capsule`` (``params``: ``radius_mm``, ``length_mm``; the segment runs along the
    body's z axis, centred on its origin), ``box`` (``size_mm``: edge lengths, centred),
    ``cylinder`` (``radius_mm``, ``length_mm``, along z, centred), ``mesh`` (``vertices_mm``
    ``(k, 3)`` and ``faces (f, 3)`` in the body frame) or ``plane`` (the floor: ``z_mm``, the
    body frame on the plane with z up, ``size_mm`` the square drawn).
    """

    name: str
    kind: str
    params: dict
    T_global_body: np.ndarray  # (..., 4, 4): one pose per posture for robot and tool bodies
    group: str


def posed_bodies(job: Any, q, rail_mm: float) -> list[PosedBody]:
    """Every collision body of the job in the global frame, at the postures ``q``.

    Parameters
    ----------
    job : millpose.job.Job
    q : array_like, shape (6,) or (n, 6)
        Serial joints [rad] (e.g. ``Result.q``, one row per CL point); the tool pose follows
        from them (``fk(q) @ T_flange_tool``), so alpha is not needed.
    rail_mm : float
        Rail position [mm].

    Returns
    -------
    list of PosedBody
        Robot link bodies (group ``robot``), the carriage, the tool bodies, the obstacles, the
        workpiece and the floor, in that order. Robot, carriage and tool bodies have
        ``T_global_body`` of shape ``q.shape[:-1] + (4, 4)``; fixed bodies ``(4, 4)``.
    """
    from millpose.robot.kinematics import fk_frames

    world = build_world(job.robot, job.tool, job.cell)
    q = np.asarray(q, dtype=float)
    T_global_base = job.cell.T_global_base(rail_mm)
    frames = T_global_base @ fk_frames(job.robot, q)  # (..., 6, 4, 4) in the global frame
    T_global_tool = frames[..., 5, :, :] @ job.tool.T_flange_tool
    out: list[PosedBody] = []
    for b, g in zip(world.bodies, world.groups, strict=True):
        T_frame_body = b.T_frame_body
        params: dict
        if b.shape == "capsule":
            T_frame_body, length = frame_along(*b.points_mm)
            params = {"radius_mm": float(b.radius_mm), "length_mm": float(length)}
        elif b.shape == "box":
            params = {"size_mm": b.size_mm.copy()}
        elif b.shape == "cylinder":
            params = {"radius_mm": float(b.radius_mm), "length_mm": float(b.length_mm)}
        else:
            params = {"vertices_mm": b.vertices_mm.copy(), "faces": b.faces.copy()}
        if g in ("robot", "carriage"):
            parent = (np.broadcast_to(T_global_base, q.shape[:-1] + (4, 4)) if g == "carriage" or b.link == 0
                      else frames[..., b.link - 1, :, :])
        elif g == "tool":
            parent = T_global_tool
        elif b.frame == "global":
            parent = np.eye(4)
        else:
            parent = job.cell.T_global_work
        kind = "mesh" if b.shape == "mesh" else b.shape
        out.append(PosedBody(b.name, kind, params, parent @ T_frame_body, g))
    if world.floor_z_mm is not None:
        out.append(PosedBody("floor", "plane", {"z_mm": float(world.floor_z_mm),
                                                "size_mm": 2 * _FLOOR_SIZE_MM},
                             translation(np.array([0.0, 0.0, world.floor_z_mm])), "floor"))
    return out
