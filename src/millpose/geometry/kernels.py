"""Compiled distance queries between convex bodies (numba), one pair or one posture at a time.

Shapes (``KIND_*``), each in its own body frame, with parameters ``prm (8,)``:

* ``CAPSULE``: the segment ``a = prm[0:3]``, ``b = prm[3:6]`` swept by the radius ``prm[6]``;
* ``BOX``: centred, half extents ``prm[0:3]``;
* ``CYLINDER``: centred on the z axis, radius ``prm[0]``, half length ``prm[1]``;
* ``CONVEX``: the convex hull of the vertices ``verts[vstart : vstart + vcount]``; ``prm[0:7]`` a
  capsule that contains it (segment and radius, as a capsule's), for the broad phase only;
* ``PLANE``: the half space ``z_body <= 0`` (the floor; only ever paired with a bounded body).

``pair_distance`` is exact: capsule-capsule by the closed-form closest points of two segments
(Ericson, *Real-Time Collision Detection*, 2005, sec. 5.1.9), plane pairs by the support point
along the plane normal, every other pair by GJK (Gilbert, Johnson, Keerthi 1988; the simplex
reduction of Ericson sec. 5.1.2-5.1.6 and 9.5) on the cores (a capsule's segment), minus the
radii. GJK ends when its lower bound ``v.w / |v|`` and upper bound ``|v|`` agree to
``GJK_REL_TOL`` (polytopes: exactly, after finitely many steps), or earlier where the caller only
asks whether the pair is closer than a limit (scratch row 15, see ``gjk_distance``; the posture
queries do, :func:`distance_one` does not). Overlapping bodies give a
distance <= 0: minus the overlap depth for two capsules and for plane pairs; for other pairs
``-(r_a + r_b)`` where the cores overlap (a "collides" answer, not a penetration depth).
Units: mm. Tested against coal (hpp-fcl) in ``tests/test_geometry.py``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

_CACHE = True

KIND_CAPSULE = 0
KIND_BOX = 1
KIND_CYLINDER = 2
KIND_CONVEX = 3
KIND_PLANE = 4

PARENT_BASE = 0  # robot base frame (links 1..6 are parents 1..6)
PARENT_TOOL = 7  # the tool frame: T_base_flange @ T_flange_tool
PARENT_FIXED = 8  # fixed in the cell (work or global frame): posed per rail value

GJK_MAX_ITER = 128
GJK_REL_TOL = 1e-12  # on |v|^2 - v.w relative to |v|^2 (distance to about 1e-6 of its size)
GJK_ABS_TOL = 1e-18  # |v|^2 [mm^2] below which the cores touch
GJK_SCRATCH_ROWS = 16  # rows of the (rows, 3) scratch ``G`` of gjk_distance


class BodyArrays(NamedTuple):
    """The collision world of one job as flat arrays (numba reads named fields directly).

    ``m`` bodies, ``P`` checked pairs, ``nL`` rail values.
    """

    kind: np.ndarray  # (m,) int64, KIND_*
    parent: np.ndarray  # (m,) int64, PARENT_BASE, link 1..6, PARENT_TOOL or PARENT_FIXED
    T_parent_body: np.ndarray  # (m, 4, 4)
    prm: np.ndarray  # (m, 8) shape parameters [mm], see the module docstring
    vstart: np.ndarray  # (m,) int64 first hull vertex of a CONVEX body
    vcount: np.ndarray  # (m,) int64
    verts: np.ndarray  # (V, 3) hull vertices in their body frames [mm]
    sphere: np.ndarray  # (m, 4) bounding sphere: centre in the PARENT frame, radius [mm]
    pairs: np.ndarray  # (P, 2) int64 body indices checked, sorted into ``blocks``
    T_flange_tool: np.ndarray  # (4, 4)
    T_base_fixed: np.ndarray  # (nL, m, 4, 4) T_base_body of the fixed bodies per rail value
    gbody: np.ndarray  # (G,) int64 a member of each group (bodies of one parent: posed alike)
    gsphere: np.ndarray  # (G, 4) the group's bounding sphere in that member's parent frame [mm]
    blocks: np.ndarray  # (B, 4) int64 runs of ``pairs`` between two groups: start, stop, g_a, g_b


# -- support points and simple queries ---------------------------------------------------

@njit(cache=_CACHE)
def _support(kind, T, prm, verts, vs, vc, dx, dy, dz, out):
    """The point of the body's core farthest along (dx, dy, dz) (base frame) -> ``out``."""
    lx = T[0, 0] * dx + T[1, 0] * dy + T[2, 0] * dz  # direction in the body frame
    ly = T[0, 1] * dx + T[1, 1] * dy + T[2, 1] * dz
    lz = T[0, 2] * dx + T[1, 2] * dy + T[2, 2] * dz
    if kind == KIND_CAPSULE:
        if (prm[3] - prm[0]) * lx + (prm[4] - prm[1]) * ly + (prm[5] - prm[2]) * lz >= 0.0:
            px, py, pz = prm[3], prm[4], prm[5]
        else:
            px, py, pz = prm[0], prm[1], prm[2]
    elif kind == KIND_BOX:
        px = prm[0] if lx >= 0.0 else -prm[0]
        py = prm[1] if ly >= 0.0 else -prm[1]
        pz = prm[2] if lz >= 0.0 else -prm[2]
    elif kind == KIND_CYLINDER:
        rho = math.sqrt(lx * lx + ly * ly)
        if rho > 0.0:
            px, py = prm[0] * lx / rho, prm[0] * ly / rho
        else:
            px, py = 0.0, 0.0
        pz = prm[1] if lz >= 0.0 else -prm[1]
    else:  # KIND_CONVEX
        best = -np.inf
        px, py, pz = 0.0, 0.0, 0.0
        for k in range(vs, vs + vc):
            d = verts[k, 0] * lx + verts[k, 1] * ly + verts[k, 2] * lz
            if d > best:
                best = d
                px, py, pz = verts[k, 0], verts[k, 1], verts[k, 2]
    out[0] = T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3]
    out[1] = T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3]
    out[2] = T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3]


@njit(cache=_CACHE, inline="always")
def _sweep_radius(kind, prm):
    return prm[6] if kind == KIND_CAPSULE else 0.0


@njit(cache=_CACHE)
def _segment_distance(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z):
    """Distance between segments p1-q1 and p2-q2 (Ericson 5.1.9, with the degenerate cases)."""
    return math.sqrt(_segment_distance2(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z))


@njit(cache=_CACHE)
def _segment_distance2(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z):
    """The squared distance between segments p1-q1 and p2-q2."""
    dx, dy, dz = _segment_delta(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z)
    return dx * dx + dy * dy + dz * dz


@njit(cache=_CACHE, inline="always")
def _segment_delta(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z):
    """The closest point of segment p1-q1 minus that of segment p2-q2."""
    d1x, d1y, d1z = q1x - p1x, q1y - p1y, q1z - p1z
    d2x, d2y, d2z = q2x - p2x, q2y - p2y, q2z - p2z
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-12
    if a <= eps and e <= eps:
        s, t = 0.0, 0.0
    elif a <= eps:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps * a * e else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    return (p1x + d1x * s - p2x - d2x * t, p1y + d1y * s - p2y - d2y * t,
            p1z + d1z * s - p2z - d2z * t)


@njit(cache=_CACHE, inline="always")
def _apply(T, x, y, z, k):
    return T[k, 0] * x + T[k, 1] * y + T[k, 2] * z + T[k, 3]


@njit(cache=_CACHE)
def _capsules(Ta, pa, Tb, pb):
    """Distance between two posed capsules (may be negative: minus the overlap depth)."""
    d = _segment_distance(_apply(Ta, pa[0], pa[1], pa[2], 0), _apply(Ta, pa[0], pa[1], pa[2], 1),
                          _apply(Ta, pa[0], pa[1], pa[2], 2), _apply(Ta, pa[3], pa[4], pa[5], 0),
                          _apply(Ta, pa[3], pa[4], pa[5], 1), _apply(Ta, pa[3], pa[4], pa[5], 2),
                          _apply(Tb, pb[0], pb[1], pb[2], 0), _apply(Tb, pb[0], pb[1], pb[2], 1),
                          _apply(Tb, pb[0], pb[1], pb[2], 2), _apply(Tb, pb[3], pb[4], pb[5], 0),
                          _apply(Tb, pb[3], pb[4], pb[5], 1), _apply(Tb, pb[3], pb[4], pb[5], 2))
    return d - pa[6] - pb[6]


@njit(cache=_CACHE)
def _plane_distance(Tp, kind, T, prm, verts, vs, vc, s):
    """Signed distance of a body above the plane z_body = 0 of ``Tp`` (solid below)."""
    nx, ny, nz = Tp[0, 2], Tp[1, 2], Tp[2, 2]
    _support(kind, T, prm, verts, vs, vc, -nx, -ny, -nz, s)
    return (nx * (s[0] - Tp[0, 3]) + ny * (s[1] - Tp[1, 3]) + nz * (s[2] - Tp[2, 3])
            - _sweep_radius(kind, prm))


# -- GJK ----------------------------------------------------------------------------------

@njit(cache=_CACHE, inline="always")
def _dot(W, i, x, y, z):
    return W[i, 0] * x + W[i, 1] * y + W[i, 2] * z


@njit(cache=_CACHE)
def _closest_segment(W, n, v):
    """Closest point to the origin of segment W[0]-W[1]; reduces W; returns the new size."""
    ax, ay, az = W[0, 0], W[0, 1], W[0, 2]
    ex, ey, ez = W[1, 0] - ax, W[1, 1] - ay, W[1, 2] - az
    den = ex * ex + ey * ey + ez * ez
    t = -(ax * ex + ay * ey + az * ez) / den if den > 0.0 else 0.0
    if t <= 0.0:
        v[0], v[1], v[2] = ax, ay, az
        return 1
    if t >= 1.0:
        W[0, 0], W[0, 1], W[0, 2] = W[1, 0], W[1, 1], W[1, 2]
        v[0], v[1], v[2] = W[0, 0], W[0, 1], W[0, 2]
        return 1
    v[0], v[1], v[2] = ax + t * ex, ay + t * ey, az + t * ez
    return 2


@njit(cache=_CACHE, inline="always")
def _keep(W, idx0, idx1, idx2, n):
    """Keep rows idx0, idx1 (n of them, in this order) of W at the top; idx_k >= k, so the
    copies in order never overwrite a row still to be read."""
    for c in range(3):
        W[0, c] = W[idx0, c]
    if n > 1:
        for c in range(3):
            W[1, c] = W[idx1, c]


@njit(cache=_CACHE)
def _closest_triangle(W, v):  # noqa: C901 (Ericson's region tests, written out)
    """Closest point to the origin of triangle W[0..2] (Ericson 5.1.5); reduces W."""
    ax, ay, az = W[0, 0], W[0, 1], W[0, 2]
    abx, aby, abz = W[1, 0] - ax, W[1, 1] - ay, W[1, 2] - az
    acx, acy, acz = W[2, 0] - ax, W[2, 1] - ay, W[2, 2] - az
    apx, apy, apz = -ax, -ay, -az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        v[0], v[1], v[2] = ax, ay, az
        return 1
    bpx, bpy, bpz = -W[1, 0], -W[1, 1], -W[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        _keep(W, 1, 0, 0, 1)
        v[0], v[1], v[2] = W[0, 0], W[0, 1], W[0, 2]
        return 1
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        v[0], v[1], v[2] = ax + t * abx, ay + t * aby, az + t * abz
        return 2  # keeps W[0], W[1]
    cpx, cpy, cpz = -W[2, 0], -W[2, 1], -W[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        _keep(W, 2, 0, 0, 1)
        v[0], v[1], v[2] = W[0, 0], W[0, 1], W[0, 2]
        return 1
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        v[0], v[1], v[2] = ax + t * acx, ay + t * acy, az + t * acz
        _keep(W, 0, 2, 0, 2)
        return 2
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        v[0] = W[1, 0] + t * (W[2, 0] - W[1, 0])
        v[1] = W[1, 1] + t * (W[2, 1] - W[1, 1])
        v[2] = W[1, 2] + t * (W[2, 2] - W[1, 2])
        _keep(W, 1, 2, 0, 2)
        return 2
    den = va + vb + vc
    if den == 0.0:  # degenerate (collinear) triangle: the best of its edges
        return _closest_segment(W, 2, v)
    s = vb / den
    t = vc / den
    v[0], v[1], v[2] = ax + abx * s + acx * t, ay + aby * s + acy * t, az + abz * s + acz * t
    return 3


@njit(cache=_CACHE)
def _closest_tetrahedron(W, v, tmpW, tv, keep):
    """Closest point to the origin of tetrahedron W[0..3]; 4 when the origin is inside."""
    best = np.inf
    best_n = 4
    v[0], v[1], v[2] = 0.0, 0.0, 0.0
    faces = ((0, 1, 2, 3), (0, 2, 3, 1), (0, 3, 1, 2), (1, 3, 2, 0))
    for f in faces:
        i, j, k, o = f
        # origin and the opposite vertex on different sides of the face plane (or on it)
        ux, uy, uz = W[j, 0] - W[i, 0], W[j, 1] - W[i, 1], W[j, 2] - W[i, 2]
        wx, wy, wz = W[k, 0] - W[i, 0], W[k, 1] - W[i, 1], W[k, 2] - W[i, 2]
        nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        s_origin = -(nx * W[i, 0] + ny * W[i, 1] + nz * W[i, 2])
        s_other = nx * (W[o, 0] - W[i, 0]) + ny * (W[o, 1] - W[i, 1]) + nz * (W[o, 2] - W[i, 2])
        if s_origin * s_other >= 0.0 and s_other != 0.0:
            continue  # the origin is on the inner side of this face
        for c in range(3):
            tmpW[0, c], tmpW[1, c], tmpW[2, c] = W[i, c], W[j, c], W[k, c]
        m = _closest_triangle(tmpW, tv)
        d = tv[0] * tv[0] + tv[1] * tv[1] + tv[2] * tv[2]
        if d < best:
            best = d
            best_n = m
            v[0], v[1], v[2] = tv[0], tv[1], tv[2]
            for r in range(m):
                for c in range(3):
                    keep[r, c] = tmpW[r, c]
    if best_n == 4:
        return 4
    for r in range(best_n):
        for c in range(3):
            W[r, c] = keep[r, c]
    return best_n


@njit(cache=_CACHE)
def gjk_distance(ka, Ta, pa, kb, Tb, pb, verts, vsa, vca, vsb, vcb, G):  # noqa: C901
    """Distance between the cores of two posed convex bodies; 0 where they overlap.

    ``G (GJK_SCRATCH_ROWS, 3)`` is scratch: the simplex (rows 0-3), a face (4-6), its reduction
    (7-9), the closest point v (10), a face's closest point (11), two support points (12, 13),
    and two rows of input the caller sets: row 14 the first search direction (from a towards b;
    any nonzero vector, e.g. between the bodies' centres), row 15 ``(above, below, -)``: stop as
    soon as the distance is proven ``>= above`` (returning a lower bound, ``>= above``) or ``<
    below`` (returning an upper bound, ``< below``); ``(inf, -inf)`` for the exact distance.
    """
    W, tmpW, keep = G[0:4], G[4:7], G[7:10]
    v, tv, sa, sb = G[10], G[11], G[12], G[13]
    above, below = G[15, 0], G[15, 1]
    # start from the difference of the support points of a towards b and of b towards a
    _support(ka, Ta, pa, verts, vsa, vca, G[14, 0], G[14, 1], G[14, 2], sa)
    _support(kb, Tb, pb, verts, vsb, vcb, -G[14, 0], -G[14, 1], -G[14, 2], sb)
    v[0], v[1], v[2] = sa[0] - sb[0], sa[1] - sb[1], sa[2] - sb[2]
    W[0, 0], W[0, 1], W[0, 2] = v[0], v[1], v[2]  # the simplex starts as that point, so that
    n = 1  # |v| decreases at every step from here on
    # the best lower bound so far (> 0 proves the cores apart): first the gap along the first
    # direction, then v.w / |v|
    dd = math.sqrt(G[14, 0] * G[14, 0] + G[14, 1] * G[14, 1] + G[14, 2] * G[14, 2])
    lower = 0.0 if dd == 0.0 else max(0.0, -(G[14, 0] * v[0] + G[14, 1] * v[1] + G[14, 2] * v[2]) / dd)
    if lower >= above:
        return lower
    for _ in range(GJK_MAX_ITER):
        vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if vv <= GJK_ABS_TOL:
            return 0.0
        _support(ka, Ta, pa, verts, vsa, vca, -v[0], -v[1], -v[2], sa)
        _support(kb, Tb, pb, verts, vsb, vcb, v[0], v[1], v[2], sb)
        wx, wy, wz = sa[0] - sb[0], sa[1] - sb[1], sa[2] - sb[2]
        vw = v[0] * wx + v[1] * wy + v[2] * wz
        if vw > 0.0:
            lower = max(lower, vw / math.sqrt(vv))
            if lower >= above:  # proven at least that far apart: the caller needs no more
                return lower
        if vv - vw <= GJK_REL_TOL * vv:
            return math.sqrt(vv)
        if below > 0.0 and vv < below * below:  # proven closer than ``below`` (an upper bound)
            return math.sqrt(vv)
        repeated = False
        for r in range(n):
            if W[r, 0] == wx and W[r, 1] == wy and W[r, 2] == wz:
                repeated = True
        if repeated:  # no progress possible: v is as close as it gets
            return math.sqrt(vv)
        W[n, 0], W[n, 1], W[n, 2] = wx, wy, wz
        n += 1
        if n == 2:
            n = _closest_segment(W, n, v)
        elif n == 3:
            n = _closest_triangle(W, v)
        else:
            n = _closest_tetrahedron(W, v, tmpW, tv, keep)
            if n == 4:
                # "origin inside" with a positive lower bound is a rounding artefact: the new
                # point lay (all but) in the plane of the triangle, a sliver tetrahedron, which
                # happens when v has converged to just above GJK_REL_TOL (seen between the
                # polytopes of abb_irb6640_185_280 links 2 and 4: 0 returned for 61.6 mm). The
                # lower bound is then the distance to ~1e-10 of it, and never above it.
                return lower if lower > 0.0 else 0.0
        vnew = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if vnew >= vv:  # numerical stall: the previous bound holds
            return math.sqrt(min(vv, vnew))
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


@njit(cache=_CACHE)
def pair_distance(ka, Ta, pa, kb, Tb, pb, verts, vsa, vca, vsb, vcb, G):
    """Distance [mm] between two posed bodies (see the module docstring); <= 0 in contact.

    GJK pairs read their first direction and stopping bounds from ``G`` rows 14, 15
    (:func:`gjk_distance`); capsule and plane pairs ignore them."""
    if ka == KIND_PLANE:
        return _plane_distance(Ta, kb, Tb, pb, verts, vsb, vcb, G[12])
    if kb == KIND_PLANE:
        return _plane_distance(Tb, ka, Ta, pa, verts, vsa, vca, G[12])
    if ka == KIND_CAPSULE and kb == KIND_CAPSULE:
        return _capsules(Ta, pa, Tb, pb)
    return (gjk_distance(ka, Ta, pa, kb, Tb, pb, verts, vsa, vca, vsb, vcb, G)
            - _sweep_radius(ka, pa) - _sweep_radius(kb, pb))


@njit(cache=_CACHE)
def distance_one(ka, Ta, pa, va, kb, Tb, pb, vb):
    """:func:`pair_distance` of two bodies given with their own vertex arrays (for tests)."""
    verts = np.concatenate((va, vb))
    G = np.empty((GJK_SCRATCH_ROWS, 3))
    G[14, 0], G[14, 1], G[14, 2] = 1.0, 0.0, 0.0
    G[15, 0], G[15, 1], G[15, 2] = np.inf, -np.inf, 0.0
    return pair_distance(ka, Ta, pa, kb, Tb, pb, verts, 0, va.shape[0], va.shape[0], vb.shape[0], G)


# -- one posture --------------------------------------------------------------------------
#
# Broad phase in two levels: the bodies of one parent (a robot link, the tool, one fixed body)
# form a group with one bounding sphere; ``blocks`` are the runs of ``pairs`` between two groups.
# A block whose group spheres are farther apart than the limit is skipped whole; inside a block,
# a pair whose body spheres are farther apart is skipped. Capsule pairs (the robot links) use
# their segment end points in the base frame, posed once per posture, and compare squared
# distances where only "closer than the clearance" is asked.

class PostureScratch(NamedTuple):
    """Per-thread scratch of :func:`posture_clearance`."""

    T_base_tool: np.ndarray  # (4, 4)
    posed: np.ndarray  # (m, 4, 4) T_base_body
    seg: np.ndarray  # (m, 6) a capsule's (a convex body's enclosing capsule's) segment in the base frame
    done: np.ndarray  # (m,) bool: posed this posture
    cdone: np.ndarray  # (m,) bool: bounding-sphere centre placed this posture
    centre: np.ndarray  # (m, 3) bounding-sphere centres in the base frame
    gcentre: np.ndarray  # (G, 3) group-sphere centres in the base frame
    G: np.ndarray  # (GJK_SCRATCH_ROWS, 3) GJK scratch (rows 14, 15 set per pair: see gjk_distance)
    last: np.ndarray  # (1,) int64 the pair found by the last posture_collides (-1: none)


@njit(cache=_CACHE)
def posture_scratch(bodies):
    m = bodies.kind.shape[0]
    return PostureScratch(np.empty((4, 4)), np.empty((m, 4, 4)), np.empty((m, 6)),
                          np.zeros(m, dtype=np.bool_), np.zeros(m, dtype=np.bool_), np.empty((m, 3)),
                          np.empty((bodies.gbody.shape[0], 3)), np.empty((GJK_SCRATCH_ROWS, 3)),
                          np.full(1, -1, dtype=np.int64))


# The helpers below take plain arrays, not the named tuples: a call that passes a tuple of
# arrays counts references on every member, which cost more than the geometry here.

@njit(cache=_CACHE, inline="always")
def _parent_pose(parent, b, frames, Tfix, Ttool):
    p = parent[b]
    if p == PARENT_FIXED:
        return Tfix[b]
    if p == PARENT_TOOL:
        return Ttool
    return frames[p - 1]


@njit(cache=_CACHE, inline="always")
def _pose(kind, parent, Tpb, prm, b, frames, Tfix, Ttool, posed, seg, done):
    """T_base_body of body b (once per posture); a capsule's end points in the base frame too."""
    if not done[b]:
        p = parent[b]
        A = Tpb[b]
        if p == PARENT_BASE:
            for r in range(4):
                for c in range(4):
                    posed[b, r, c] = A[r, c]
        else:
            P = _parent_pose(parent, b, frames, Tfix, Ttool)
            for r in range(3):
                for c in range(4):
                    posed[b, r, c] = P[r, 0] * A[0, c] + P[r, 1] * A[1, c] + P[r, 2] * A[2, c]
                posed[b, r, 3] += P[r, 3]
            posed[b, 3, 0], posed[b, 3, 1], posed[b, 3, 2], posed[b, 3, 3] = 0.0, 0.0, 0.0, 1.0
        if kind[b] == KIND_CAPSULE or kind[b] == KIND_CONVEX:  # a convex body's enclosing capsule
            for r in range(3):
                seg[b, r] = (posed[b, r, 0] * prm[b, 0] + posed[b, r, 1] * prm[b, 1]
                             + posed[b, r, 2] * prm[b, 2] + posed[b, r, 3])
                seg[b, 3 + r] = (posed[b, r, 0] * prm[b, 3] + posed[b, r, 1] * prm[b, 4]
                                 + posed[b, r, 2] * prm[b, 5] + posed[b, r, 3])
        done[b] = True


@njit(cache=_CACHE, inline="always")
def _place(parent, b, c, frames, Tfix, Ttool, out, r):
    """``out[r]`` = the point ``c`` (in body b's parent frame; a fixed body's own frame), in the
    base frame."""
    if parent[b] == PARENT_BASE:
        out[r, 0], out[r, 1], out[r, 2] = c[0], c[1], c[2]
    else:
        P = _parent_pose(parent, b, frames, Tfix, Ttool)
        for k in range(3):
            out[r, k] = P[k, 0] * c[0] + P[k, 1] * c[1] + P[k, 2] * c[2] + P[k, 3]


@njit(cache=_CACHE)
def _begin_posture(bodies, frames, l, sc):
    """Tool pose, group-sphere centres in the base frame, and nothing posed yet."""
    F, Tf, Tt = frames[5], bodies.T_flange_tool, sc.T_base_tool
    for r in range(3):
        for c in range(4):
            Tt[r, c] = F[r, 0] * Tf[0, c] + F[r, 1] * Tf[1, c] + F[r, 2] * Tf[2, c]
        Tt[r, 3] += F[r, 3]
    Tt[3, 0], Tt[3, 1], Tt[3, 2], Tt[3, 3] = 0.0, 0.0, 0.0, 1.0
    sc.done[:] = False
    sc.cdone[:] = False
    parent, Tfix, gbody, gsphere, gcentre = bodies.parent, bodies.T_base_fixed[l], bodies.gbody, \
        bodies.gsphere, sc.gcentre
    for g in range(gbody.shape[0]):
        _place(parent, gbody[g], gsphere[g], frames, Tfix, Tt, gcentre, g)


@njit(cache=_CACHE, inline="always")
def _apart(ca, ra, cb, rb, limit):
    dx, dy, dz = ca[0] - cb[0], ca[1] - cb[1], ca[2] - cb[2]
    reach = ra + rb + limit
    return dx * dx + dy * dy + dz * dz > reach * reach


@njit(cache=_CACHE, inline="always")
def _above(Tp, c, r):
    """A lower bound of the distance above the plane z = 0 of ``Tp`` (solid below) of a body
    inside the sphere (centre ``c`` in the base frame, radius ``r``)."""
    return (Tp[0, 2] * (c[0] - Tp[0, 3]) + Tp[1, 2] * (c[1] - Tp[1, 3]) + Tp[2, 2] * (c[2] - Tp[2, 3])
            - r)


@njit(cache=_CACHE, inline="always")
def _box_gap(T, prm, c, r):
    """A lower bound of the distance between a posed box (``T`` = T_base_box, half extents
    ``prm[:3]``) and a body inside the sphere (centre ``c``, radius ``r``): the largest gap along
    the box's axes (a separating face normal)."""
    gap = -np.inf
    for k in range(3):
        x = (T[0, k] * (c[0] - T[0, 3]) + T[1, k] * (c[1] - T[1, 3]) + T[2, k] * (c[2] - T[2, 3]))
        g = abs(x) - prm[k] - r
        if g > gap:
            gap = g
    return gap


@njit(cache=_CACHE, inline="always")
def _gjk_inputs(G, ci, cj, rr, limit, first):
    """GJK's first direction (centre of i towards centre of j) and its stopping bounds: a pair
    is only wanted when closer than ``limit``; ``first`` asks no more than whether it is."""
    G[14, 0], G[14, 1], G[14, 2] = cj[0] - ci[0], cj[1] - ci[1], cj[2] - ci[2]
    G[15, 0] = limit + rr
    G[15, 1] = limit + rr if first else -np.inf


@njit(cache=_CACHE)
def _scan(bodies, frames, l, sc, limit, first):  # noqa: C901 (the two-level broad phase, in one place)
    """The pairs closer than ``limit`` [mm]: with ``first``, (0, k) of the first one found (k = -1:
    none, exact distances not computed); otherwise (the smallest distance below ``limit``, its
    pair; ``limit`` shrinks to the best so far). With ``first``, the pair the previous call found
    is tried before the others (neighbouring postures of a batch tend to collide alike)."""
    _begin_posture(bodies, frames, l, sc)
    if first and sc.last[0] >= 0:
        k = sc.last[0]
        i, j = bodies.pairs[k, 0], bodies.pairs[k, 1]
        Tfix, Tt = bodies.T_base_fixed[l], sc.T_base_tool
        _pose(bodies.kind, bodies.parent, bodies.T_parent_body, bodies.prm, i, frames, Tfix, Tt, sc.posed,
              sc.seg, sc.done)
        _pose(bodies.kind, bodies.parent, bodies.T_parent_body, bodies.prm, j, frames, Tfix, Tt, sc.posed,
              sc.seg, sc.done)
        _gjk_inputs(sc.G, sc.posed[i, :3, 3], sc.posed[j, :3, 3], _sweep_radius(bodies.kind[i], bodies.prm[i])
                    + _sweep_radius(bodies.kind[j], bodies.prm[j]), limit, True)
        if pair_distance(bodies.kind[i], sc.posed[i], bodies.prm[i], bodies.kind[j], sc.posed[j],
                         bodies.prm[j], bodies.verts, bodies.vstart[i], bodies.vcount[i],
                         bodies.vstart[j], bodies.vcount[j], sc.G) < limit:
            return 0.0, k
    kind, parent, Tpb, prm, sphere = bodies.kind, bodies.parent, bodies.T_parent_body, bodies.prm, \
        bodies.sphere
    pairs, blocks, gsphere, gbody = bodies.pairs, bodies.blocks, bodies.gsphere, bodies.gbody
    Tfix, Tt, posed, seg, done = bodies.T_base_fixed[l], sc.T_base_tool, sc.posed, sc.seg, sc.done
    centre, cdone, gcentre = sc.centre, sc.cdone, sc.gcentre
    best, arg = limit, -1
    for q in range(blocks.shape[0]):
        ga, gb = blocks[q, 2], blocks[q, 3]
        plane = kind[gbody[ga]] == KIND_PLANE or kind[gbody[gb]] == KIND_PLANE
        if plane:  # the other group's sphere above the plane by more than ``best``: none closer
            gp, go = (ga, gb) if kind[gbody[ga]] == KIND_PLANE else (gb, ga)
            if _above(Tfix[gbody[gp]], gcentre[go], gsphere[go, 3]) > best:
                continue
        elif _apart(gcentre[ga], gsphere[ga, 3], gcentre[gb], gsphere[gb, 3], best):
            continue
        for k in range(blocks[q, 0], blocks[q, 1]):
            i, j = pairs[k, 0], pairs[k, 1]
            for b in (i, j):
                if not cdone[b] and kind[b] != KIND_PLANE:
                    _place(parent, b, sphere[b], frames, Tfix, Tt, centre, b)
                    cdone[b] = True
            if plane:
                ip, io = (i, j) if kind[i] == KIND_PLANE else (j, i)
                if _above(Tfix[ip], centre[io], sphere[io, 3]) > best:
                    continue
            elif _apart(centre[i], sphere[i, 3], centre[j], sphere[j, 3], best):
                continue
            _pose(kind, parent, Tpb, prm, i, frames, Tfix, Tt, posed, seg, done)
            _pose(kind, parent, Tpb, prm, j, frames, Tfix, Tt, posed, seg, done)
            # a box and the other body's sphere separated along a face normal by more than ``best``
            if kind[i] == KIND_BOX and _box_gap(posed[i], prm[i], centre[j], sphere[j, 3]) > best:
                continue
            if kind[j] == KIND_BOX and _box_gap(posed[j], prm[j], centre[i], sphere[i, 3]) > best:
                continue
            if kind[i] == KIND_CAPSULE and kind[j] == KIND_CAPSULE:
                d2 = _segment_distance2(seg[i, 0], seg[i, 1], seg[i, 2], seg[i, 3], seg[i, 4], seg[i, 5],
                                        seg[j, 0], seg[j, 1], seg[j, 2], seg[j, 3], seg[j, 4], seg[j, 5])
                reach = prm[i, 6] + prm[j, 6] + best
                if reach > 0.0 and d2 >= reach * reach:
                    continue  # not closer than ``best``
                d = math.sqrt(d2) - prm[i, 6] - prm[j, 6]
            else:
                if not plane:
                    _gjk_inputs(sc.G, centre[i], centre[j], _sweep_radius(kind[i], prm[i])
                                + _sweep_radius(kind[j], prm[j]), best, first)
                if (kind[i] == KIND_CAPSULE or kind[i] == KIND_CONVEX) and (
                        kind[j] == KIND_CAPSULE or kind[j] == KIND_CONVEX):
                    # a convex body's enclosing capsule: apart by more than ``best``, so is the body;
                    # else GJK starts along the capsules' closest points (better than the centres)
                    dx, dy, dz = _segment_delta(seg[i, 0], seg[i, 1], seg[i, 2], seg[i, 3], seg[i, 4],
                                                seg[i, 5], seg[j, 0], seg[j, 1], seg[j, 2], seg[j, 3],
                                                seg[j, 4], seg[j, 5])
                    d2 = dx * dx + dy * dy + dz * dz
                    reach = prm[i, 6] + prm[j, 6] + best
                    if reach > 0.0 and d2 >= reach * reach:
                        continue
                    if d2 > 0.0:
                        sc.G[14, 0], sc.G[14, 1], sc.G[14, 2] = -dx, -dy, -dz
                d = pair_distance(kind[i], posed[i], prm[i], kind[j], posed[j], prm[j], bodies.verts,
                                  bodies.vstart[i], bodies.vcount[i], bodies.vstart[j], bodies.vcount[j],
                                  sc.G)
            if d < best:
                if first:
                    sc.last[0] = k
                    return 0.0, k
                best, arg = d, k
    if first:
        sc.last[0] = -1
    return best, arg


@njit(cache=_CACHE)
def posture_collides(bodies, frames, l, clearance, sc):
    """True when some checked pair is closer than ``clearance`` [mm] at this posture.

    ``frames (6, 4, 4)``: the nominal DH frames 1..6 in the base frame; ``l`` the rail index.
    Stops at the first pair found.
    """
    return _scan(bodies, frames, l, sc, clearance, True)[1] >= 0


@njit(cache=_CACHE)
def posture_clearance(bodies, frames, l, sc, cap):
    """(smallest distance over the checked pairs [mm], its pair index) at this posture.

    Blocks and pairs whose bounding spheres are farther apart than the best so far (or ``cap``)
    are skipped; -1 when no pair comes closer than ``cap``.
    """
    return _scan(bodies, frames, l, sc, cap, False)
