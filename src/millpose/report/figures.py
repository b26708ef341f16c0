"""Figures of a result (matplotlib, Agg): paper Figs. 4-7 and a 3D view of the cell.

Every ``fig_*`` function takes a :class:`~millpose.results.Result` and recomputes what it
shows from its job; it returns a :class:`matplotlib.figure.Figure` and writes nothing.
:func:`save_figures` writes files.

Figures are built with the object-oriented API (``Figure`` rather than ``pyplot``):
no global figure registry, nothing to close, and the rendering backend is whatever
``savefig`` picks for the format (Agg for PNG), so importing this module never changes
the user's interactive backend.

The *chosen posture* is the result's (the optimum, for an optimization). The map ranges
are the result's search ranges: alpha over its ``alpha_range_deg`` (0..360 deg by default)
and the rail over the searched values within the rail travel (``[-900, 400]`` mm where
neither the search nor the cell bounds it).
"""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Callable
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from millpose.errormodel import Status, evaluate, evaluate_summary
from millpose.exceptions import InputError
from millpose.fileio import write_bytes_atomic
from millpose.job import Job, SearchOptions
from millpose.report import DEFAULT_MAP_STEP_DEG, DEFAULT_MAP_STEP_MM, FORMATS
from millpose.results import Result
from millpose.robot.kinematics import CONFIG_NAMES, config_name, fk_frames

__all__ = ["PostureMaps", "FIGURES", "map_ranges", "posture_maps", "shared_alpha",
           "point_alpha_map", "figure_bytes",
           "fig_maps", "fig_joints", "fig_point_alpha_map", "fig_wrench", "fig_cell_3d", "make_figures",
           "save_figures", "DEFAULT_MAP_STEP_DEG", "DEFAULT_MAP_STEP_MM"]

DEFAULT_RAIL_RANGE_MM = (-900.0, 400.0)
Progress = Callable[[str], None] | None

# Shading of the per-point map (Fig. 7); the first matching category wins.
CAUSES = (
    ("configuration change", "#ff7f0e"),  # infeasible here, feasible in another cfx
    ("unreachable", "#7f7f7f"),
    ("joint limit", "#d62728"),
    ("wrist singularity", "#9467bd"),
    ("rail range", "#8c564b"),
    ("work-plane collision", "#17becf"),
    ("collision", "#e377c2"),  # two collision bodies closer than the clearance (millpose.geometry)
)
INFEASIBLE_GREY = "0.65"
#: How each error measure (millpose.job.ERROR_MEASURES) reads on a figure.
MEASURE_TEXT = {"paper": "|a_q| + |a_k|", "depth": "|a_q + a_k|",
                "in_plane": "|(e_q + e_k)_xy|", "norm": "|e_q + e_k|"}


def _say(progress: Progress, text: str) -> None:
    if progress is not None:
        progress(text)


# -- what is shown ---------------------------------------------------------------------

def shared_alpha(result: Result) -> bool:
    """True when every point has the same alpha (the alpha x L maps show exactly that case)."""
    a = np.rad2deg(result.alpha)
    return bool(np.allclose(a, a[0]))


def map_ranges(result: Result) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(alpha_min, alpha_max)`` [deg] and ``(L_min, L_max)`` [mm] of the maps."""
    search = result.search or SearchOptions()
    a = tuple(float(v) for v in np.rad2deg(search.alpha_range_rad))
    lo, hi = result.job.cell.rail_range_mm
    if search.rail_range_mm is None and not (np.isfinite(lo) and np.isfinite(hi)):
        r = (lo if np.isfinite(lo) else DEFAULT_RAIL_RANGE_MM[0],
             hi if np.isfinite(hi) else DEFAULT_RAIL_RANGE_MM[1])
    else:
        r = search.rail_bounds_mm(result.job.cell)
    if not r[0] < r[1]:
        raise InputError(f"result: the map's rail range must be [min, max] with min < max, got "
                         f"{list(r)} mm")
    return (a[0], a[1]), (float(r[0]), float(r[1]))


def _grid(lo: float, hi: float, step: float, what: str) -> np.ndarray:
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"map step for {what} must be > 0, got {step}")
    num = (hi - lo) / step + 1
    if num > MAX_MAP_CELLS:
        option = "--map-step-deg" if what == "alpha" else "--map-step-mm"
        raise InputError(f"the map would hold more than {MAX_MAP_CELLS:.0e} cells: use a coarser {option}")
    return np.linspace(lo, hi, max(2, int(round(num))))


def _wrap(alpha_deg: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Bring angles into ``[lo, lo + 360)`` when the range spans a full turn."""
    if hi - lo >= 360.0 - 1e-9:
        return lo + np.mod(np.asarray(alpha_deg) - lo, 360.0)
    return np.asarray(alpha_deg)


@dataclasses.dataclass(frozen=True)
class PostureMaps:
    """Summary of every shared-alpha posture of a grid; arrays of shape ``(n_rail, n_alpha)``."""

    alpha_deg: np.ndarray  # (n_alpha,)
    rail_mm: np.ndarray  # (n_rail,)
    mean_abs_a_q: np.ndarray  # [mm]
    mean_abs_a_k: np.ndarray  # [mm]
    objective: np.ndarray  # [mm]
    n_infeasible: np.ndarray
    status_any: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        return self.n_infeasible == 0

    def argmin(self, values: np.ndarray) -> tuple[float, float, float] | None:
        """``(alpha_deg, rail_mm, value)`` of the smallest feasible cell, or None."""
        v = np.where(self.feasible, values, np.inf)
        if not np.isfinite(v).any():
            return None
        i, j = np.unravel_index(np.argmin(v), v.shape)
        return float(self.alpha_deg[j]), float(self.rail_mm[i]), float(v[i, j])


MAX_MAP_CELLS = 2e7  # alpha x rail values of a map (160 MB per summary array)


def posture_maps(result: Result, *, map_step_deg: float = DEFAULT_MAP_STEP_DEG,
                 map_step_mm: float = DEFAULT_MAP_STEP_MM, progress: Progress = None) -> PostureMaps:
    """Evaluate the alpha x L grid (one alpha shared by all points) with bounded memory."""
    job = result.job
    (a0, a1), (r0, r1) = map_ranges(result)
    alpha = _grid(a0, a1, map_step_deg, "alpha")
    rail = _grid(r0, r1, map_step_mm, "L")
    if alpha.size * rail.size > MAX_MAP_CELLS:
        raise InputError(f"the map would hold more than {MAX_MAP_CELLS:.0e} cells: use a coarser "
                         "--map-step-deg / --map-step-mm")
    _say(progress, f"computing alpha x L map ({alpha.size} x {rail.size} postures, "
                   f"{job.path.n} CL points) ...")
    s = evaluate_summary(job, np.deg2rad(alpha)[None, :, None], rail[:, None])
    return PostureMaps(alpha, rail, s["mean_abs_a_q_mm"], s["mean_abs_a_k_mm"], s["objective_mm"],
                       s["n_infeasible"], s["status_any"])


# -- Figs. 4 and 5 ---------------------------------------------------------------------

def fig_maps(result: Result, *, map_step_deg: float = DEFAULT_MAP_STEP_DEG,
             map_step_mm: float = DEFAULT_MAP_STEP_MM, maps: PostureMaps | None = None,
             progress: Progress = None) -> Figure:
    """Mean |a_k| and mean |a_q| + mean |a_k| over alpha x L (paper Figs. 4 and 5).

    Cells where any CL point is infeasible are masked (grey). Each panel marks its own
    feasible minimum and the chosen posture (when its alpha is shared by all points).
    """
    job = result.job
    maps = posture_maps(result, map_step_deg=map_step_deg, map_step_mm=map_step_mm,
                        progress=progress) if maps is None else maps
    (a0, a1), _ = map_ranges(result)
    fig = Figure(figsize=(13, 5.2), layout="constrained")
    axes = fig.subplots(1, 2)
    panels = (
        (maps.mean_abs_a_k, "mean |a_k| [mm]", "Compliance error: mean |a_k|  (cf. paper Fig. 4)"),
        (maps.objective, f"F = mean of {MEASURE_TEXT[job.error_measure]} [mm]",
         f"Objective: mean of {MEASURE_TEXT[job.error_measure]}  (cf. paper Fig. 5)"),
    )
    n_bad = int(np.count_nonzero(~maps.feasible))
    for ax, (values, unit, title) in zip(axes, panels, strict=True):
        cmap = matplotlib.colormaps["viridis"].with_extremes(bad=INFEASIBLE_GREY)
        data = np.ma.masked_where(~maps.feasible, values)
        mesh = ax.pcolormesh(maps.alpha_deg, maps.rail_mm, data, cmap=cmap, shading="nearest",
                             rasterized=True)
        fig.colorbar(mesh, ax=ax, label=unit, shrink=0.9)
        handles: list = [Patch(facecolor=INFEASIBLE_GREY, label=f"infeasible ({n_bad} of {data.size} cells)")]
        collides = (maps.status_any & Status.COLLISION) != 0  # collision zones, marked on the grey
        if collides.any():
            colour = dict(CAUSES)["collision"]
            ax.pcolormesh(maps.alpha_deg, maps.rail_mm,
                          np.ma.masked_where(~collides, np.zeros(collides.shape)),
                          cmap=ListedColormap([colour]), shading="nearest", rasterized=True)
            handles.append(Patch(facecolor=colour, label=f"collision ({int(collides.sum())} cells)"))
        best = maps.argmin(values)
        if best is not None:
            (h,) = ax.plot(best[0], best[1], "o", mfc="white", mec="black", ms=9, mew=1.5,
                           ls="none", label=f"map minimum {best[2]:.3f} mm at "
                                            f"({best[0]:.1f}°, {best[1]:.1f} mm)")
            handles.append(h)
        if shared_alpha(result):
            a = float(_wrap(np.rad2deg(result.alpha[0]), a0, a1))
            (h,) = ax.plot(a, result.rail_mm, "*", color="red", mec="black", ms=16, ls="none",
                           label=f"chosen posture ({a:.1f}°, {result.rail_mm:.1f} mm)")
        else:
            h = ax.axhline(result.rail_mm, color="red", ls=":", lw=2,
                           label=f"chosen L = {result.rail_mm:.1f} mm (alpha per group: not on this map)")
        handles.append(h)
        ax.set_xlabel("tool rotation alpha [deg]")
        ax.set_ylabel("rail position L [mm]")
        ax.set_title(title)
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=8.5,
                  frameon=False)
    fig.suptitle(f"{job.name}: one alpha shared by all {job.path.n} CL points, "
                 f"grid {maps.alpha_deg[1] - maps.alpha_deg[0]:.3g}° x "
                 f"{maps.rail_mm[1] - maps.rail_mm[0]:.3g} mm, "
                 f"configuration {job.configuration} ({config_name(job.configuration)})")
    return fig


# -- Fig. 6 ----------------------------------------------------------------------------

def _group_spans(ax, job: Job, *, label: bool) -> None:
    g = job.path.group
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    ends = np.r_[starts[1:], g.size] - 1
    for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
        if k % 2:
            ax.axvspan(s - 0.5, e + 0.5, color="0.93", zorder=0, lw=0)
        if label:
            ax.text((s + e) / 2, 1.01, job.path.group_names[g[s]], transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=8, color="0.3")


def fig_joints(result: Result) -> Figure:
    """The six controller axis angles along the CL points at the chosen posture (paper Fig. 6).

    Joint limits (dashed) are drawn in the controller convention: limits given in the
    serial convention of a parallelogram arm become curves for axis 3.
    """
    job, robot, ev = result.job, result.job.robot, result.evaluation
    q = result.q  # axes 4 and 6 as the robot turns them: continuous along the path
    qc = np.rad2deg(result.q_controller)  # (n, 6)
    lim = np.rad2deg(robot.limits_rad)  # (6, 2) in robot.limits_convention
    idx = np.arange(job.path.n)
    lim_c = np.broadcast_to(lim[None], (job.path.n, 6, 2)).copy()
    if robot.limits_convention == "serial" and robot.coupling == "parallelogram_23":
        # serial q3 = controller q3 - q2, so its limits move with q2
        q2 = np.rad2deg(q[:, 1])
        lim_c[:, 2, :] += q2[:, None]
    fig = Figure(figsize=(13, 6.5), layout="constrained")
    axes = fig.subplots(2, 3, sharex=True)
    for j, ax in enumerate(axes.ravel()):
        _group_spans(ax, job, label=True)
        ax.plot(idx, qc[:, j], "-", color="C0", marker=".", ms=4, lw=1.5, label=f"A{j + 1}")
        for side in (0, 1):
            ax.plot(idx, lim_c[:, j, side], "--", color="C3", lw=1.2,
                    label="joint limit" if side == 0 else "_nolegend_")
        margin = np.minimum(qc[:, j] - lim_c[:, j, 0], lim_c[:, j, 1] - qc[:, j]).min()
        ax.set_title(f"axis {j + 1}: {qc[:, j].min():.1f}° .. {qc[:, j].max():.1f}°, "
                     f"min margin {margin:.1f}°", fontsize=10, pad=14)
        ax.set_ylabel(f"A{j + 1} [deg]")
        bad = ev.status != 0
        if bad.any():
            ax.plot(idx[bad], qc[bad, j], "x", color="red", ms=6, label="infeasible point")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("CL point index")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(f"Controller axis angles along the path at {_alpha_text(result)}, "
                 f"L = {result.rail_mm:.1f} mm "
                 f"(configuration {job.configuration}, {config_name(job.configuration)}; "
                 f"limits in {robot.limits_convention} convention)  (cf. paper Fig. 6)")
    return fig


# -- Fig. 7 ----------------------------------------------------------------------------

def _alpha_text(result: Result) -> str:
    return (f"alpha = {_wrap(np.rad2deg(result.alpha[0]), 0, 360):.1f}°" if shared_alpha(result)
            else "alpha per group")


def _cause_index(status: np.ndarray, other_ok: np.ndarray) -> np.ndarray:
    """Category index into CAUSES per cell (-1 = feasible)."""
    cat = np.full(status.shape, -1, dtype=int)
    rules = (
        (status != 0) & other_ok,
        (status & Status.UNREACHABLE) != 0,
        (status & Status.JOINT_LIMIT) != 0,
        (status & Status.WRIST_SINGULARITY) != 0,
        (status & Status.RAIL_RANGE) != 0,
        (status & Status.WORK_PLANE) != 0,
        (status & Status.COLLISION) != 0,
    )
    for k in range(len(rules) - 1, -1, -1):  # first rule wins
        cat[rules[k]] = k
    return cat


def point_alpha_map(result: Result, *, map_step_deg: float = DEFAULT_MAP_STEP_DEG,
                    progress: Progress = None) -> dict[str, np.ndarray]:
    """|a_q| + |a_k| per CL point and alpha at the chosen L, with the infeasibility causes.

    Returns ``alpha_deg (n_alpha,)``, ``error (n_alpha, n)`` [mm], ``status (n_alpha, n)``,
    ``other_config_ok (n_alpha, n)`` (some other configuration is feasible there) and
    ``cause (n_alpha, n)`` (index into ``CAUSES``, -1 = feasible).
    """
    job = result.job
    (a0, a1), _ = map_ranges(result)
    alpha = _grid(a0, a1, map_step_deg, "alpha")
    n = job.path.n
    _say(progress, f"computing point x alpha map at L = {result.rail_mm:.1f} mm "
                   f"({alpha.size} x {n}, 8 configurations) ...")
    A = np.deg2rad(alpha)[:, None] * np.ones(n)
    ev = evaluate(job, A, result.rail_mm, joints=False)
    other_ok = np.zeros(ev.status.shape, dtype=bool)
    for c in CONFIG_NAMES:
        if c != job.configuration:
            other_ok |= evaluate(job.replace(configuration=c), A, result.rail_mm,
                                 joints=False).feasible
    return {"alpha_deg": alpha, "error": ev.error_mm, "status": ev.status,
            "other_config_ok": other_ok, "cause": _cause_index(ev.status, other_ok)}


def fig_point_alpha_map(result: Result, *, map_step_deg: float = DEFAULT_MAP_STEP_DEG,
                        data: dict | None = None, progress: Progress = None) -> Figure:
    """|a_q| + |a_k| per CL point against alpha at the chosen L (paper Fig. 7).

    The chosen alpha path is drawn over it; infeasible cells are shaded by cause.
    "configuration change" marks cells where the chosen configuration is infeasible
    but another one (cfx 0..7) is feasible.
    """
    job = result.job
    (a0, a1), _ = map_ranges(result)
    d = point_alpha_map(result, map_step_deg=map_step_deg, progress=progress) \
        if data is None else data
    idx = np.arange(job.path.n)
    fig = Figure(figsize=(13, 5.8), layout="constrained")
    ax = fig.subplots()
    ok = d["status"] == 0
    mesh = ax.pcolormesh(idx, d["alpha_deg"], np.ma.masked_where(~ok, d["error"]), cmap="viridis",
                         shading="nearest", rasterized=True)
    fig.colorbar(mesh, ax=ax, label=f"{MEASURE_TEXT[job.error_measure]} at the point [mm]", pad=0.01)
    colours = ListedColormap([c for _, c in CAUSES])
    ax.pcolormesh(idx, d["alpha_deg"], np.ma.masked_where(ok, d["cause"]), cmap=colours,
                  vmin=-0.5, vmax=len(CAUSES) - 0.5, shading="nearest", rasterized=True)
    _group_spans(ax, job, label=True)
    for s in np.flatnonzero(job.path.group[1:] != job.path.group[:-1]):
        ax.axvline(s + 0.5, color="white", lw=0.8, ls=":")
    path = _wrap(np.rad2deg(result.alpha), a0, a1)
    (hp,) = ax.plot(idx, path, "-", color="red", lw=2.2, marker=".", ms=5, drawstyle="steps-mid",
                    label="chosen alpha" + (" (optimum)" if result.optimization else ""))
    handles: list = [hp]
    for k, (name, colour) in enumerate(CAUSES):
        count = int(np.count_nonzero(d["cause"] == k))
        if name in ("rail range", "work-plane collision", "collision") and count == 0:
            continue
        handles.append(Patch(facecolor=colour, label=f"{name} ({count} cells)"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=len(handles),
              fontsize=9, frameon=False)
    ax.set_xlim(-0.5, job.path.n - 0.5)
    ax.set_xlabel("CL point index")
    ax.set_ylabel("tool rotation alpha [deg]")
    ax.set_title(f"{job.name}: error per CL point and alpha at L = {result.rail_mm:.1f} mm, "
                 f"configuration {job.configuration} ({config_name(job.configuration)})  "
                 "(cf. paper Fig. 7)", pad=16)
    return fig


# -- the loads -------------------------------------------------------------------------

def fig_wrench(result: Result) -> Figure:
    """The milling wrench at every CL point, CL frame: the force components [N] and the moment
    magnitude [N m], as the job's process gives them (fixed, milling or drilling)."""
    job = result.job
    w = job.wrench_cl
    idx = np.arange(job.path.n)
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    ax = fig.subplots()
    _group_spans(ax, job, label=True)
    for k, (name, colour) in enumerate((("F_x (depth)", "C0"), ("F_y (feed)", "C1"),
                                        ("F_z (tool axis)", "C2"))):
        ax.plot(idx, w[:, k], "-", marker=".", ms=4, color=colour, label=f"{name} [N]")
    ax.set_xlabel("CL point index")
    ax.set_ylabel("force on the tool, CL frame [N]")
    ax.axhline(0.0, color="0.5", lw=0.8)
    twin = ax.twinx()
    moment = np.linalg.norm(w[:, 3:], axis=1) / 1000.0
    twin.plot(idx, moment, "--", color="C3", label="|M| [N m]")
    twin.set_ylim(0.0, 1.1 * moment.max() if moment.max() > 0 else 1.0)
    twin.set_ylabel("moment at the CL point |M| [N m]")
    lines = [*ax.get_lines()[:3], *twin.get_lines()]
    ax.legend(handles=lines, loc="upper right", fontsize=8)
    ax.set_title(f"{job.name}: wrench of the workpiece on the tool at each CL point "
                 f"(process: {job.process_model})", pad=16)
    return fig


# -- 3D view ---------------------------------------------------------------------------

def _body_point(result: Result, picks: np.ndarray) -> int:
    """The CL point whose bodies the cell figure draws: the closest approach, else the first."""
    c = result.clearance
    if c is not None and np.any(np.isfinite(c["min_clearance_mm"])):
        return int(np.nanargmin(c["min_clearance_mm"]))
    return int(picks[0])


def _draw_bodies(ax, result: Result, point: int) -> np.ndarray:
    """The job's collision bodies at CL point ``point``, as translucent surfaces; their vertices."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from millpose.geometry.world import posed_bodies
    from millpose.report.view3d import GROUP_COLORS, body_mesh

    bodies = posed_bodies(result.job, result.q[point], result.rail_mm)
    out = [np.zeros((0, 3))]
    for k, b in enumerate(bodies):
        if b.kind == "plane":  # the floor: not drawn, it would hide the cell
            continue
        mesh = body_mesh(b)
        V = mesh.vertices @ b.T_global_body[:3, :3].T + b.T_global_body[:3, 3]
        colour = GROUP_COLORS.get(b.group, "#9a9a9a")
        first = all(o.group != b.group for o in bodies[:k])
        ax.add_collection3d(Poly3DCollection(
            V[mesh.faces], facecolor=colour, edgecolor="none", alpha=0.3,
            label=(f"{b.group} bodies at CL point {point}") if first else "_nolegend_"))
        out.append(V)
    return np.vstack(out)


def fig_cell_3d(result: Result, *, n_robots: int = 4, n_frames: int = 8) -> Figure:
    """The cell in the global frame: rail, CL points with frames, robot stick figures.

    The robot is drawn at ``n_robots`` CL points of the chosen posture from the frame
    origins of the nominal model (base, axes 1..6, flange) and the tool centre point.
    """
    job = result.job
    cell, path, rail_mm = job.cell, job.path, result.rail_mm
    T_global_cl = cell.T_global_work @ path.T_work_cl  # (n, 4, 4)
    P = T_global_cl[:, :3, 3]
    lo, hi = cell.rail_range_mm
    lo = lo if np.isfinite(lo) else min(DEFAULT_RAIL_RANGE_MM[0], rail_mm)
    hi = hi if np.isfinite(hi) else max(DEFAULT_RAIL_RANGE_MM[1], rail_mm)
    rail = cell.rail_axis[None] * np.array([lo, hi])[:, None]  # (2, 3)

    ev = result.evaluation
    picks = np.unique(np.linspace(0, path.n - 1, min(n_robots, path.n)).round().astype(int))
    T_global_base = cell.T_global_base(rail_mm)
    frames = T_global_base @ fk_frames(job.robot, result.q[picks])  # (k, 6, 4, 4)
    tcp = frames[:, 5] @ job.tool.T_flange_tool

    fig = Figure(figsize=(10, 8.5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.plot(*rail.T, color="0.3", lw=5, alpha=0.5, solid_capstyle="butt",
            label=f"rail, L in [{lo:.0f}, {hi:.0f}] mm")
    base_o = T_global_base[:3, 3]
    ax.scatter(*base_o, color="black", s=60, marker="s", label=f"robot base at L = {rail_mm:.1f} mm")
    for gi, gname in enumerate(path.group_names):
        sel = path.group == gi
        ax.plot(*P[sel].T, ".-", ms=4, lw=1, color=f"C{gi % 10}", label=f"CL points {gname}")
    scale = 0.1 * max(np.ptp(P, axis=0).max(), 200.0)
    fidx = np.unique(np.linspace(0, path.n - 1, min(n_frames, path.n)).round().astype(int))
    for axis, colour in enumerate(("red", "green", "blue")):
        d = T_global_cl[fidx, :3, axis] * scale
        ax.quiver(*P[fidx].T, *d.T, color=colour, lw=1.2, label=f"CL frame {'xyz'[axis]} axis")
    for k, i in enumerate(picks):
        chain = np.vstack([base_o, frames[k, :, :3, 3], tcp[k, :3, 3]])
        ok = ev.status[i] == 0
        ax.plot(*chain.T, marker="o", color="0.15" if ok else "red", lw=2.2, ms=3.5,
                alpha=0.85, ls="-" if ok else "--", gid="robot",
                label=("robot (nominal model) at CL points " + ", ".join(map(str, picks)))
                if k == 0 else "_nolegend_")
    body_pts = _draw_bodies(ax, result, _body_point(result, picks))
    pts = np.vstack([P, rail, base_o[None], frames[:, :, :3, 3].reshape(-1, 3), tcp[:, :3, 3], body_pts])
    centre = (pts.max(0) + pts.min(0)) / 2
    half = (pts.max(0) - pts.min(0)).max() / 2 * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x_global [mm]")
    ax.set_ylabel("y_global [mm]")
    ax.set_zlabel("z_global [mm]")
    ax.view_init(elev=25, azim=-60)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{job.name}: cell in the global frame at {_alpha_text(result)}, "
                 f"L = {rail_mm:.1f} mm (equal axis scaling)")
    return fig


# -- all figures, files ----------------------------------------------------------------

FIGURES = ("maps", "joints", "point_alpha_map", "wrench", "cell_3d")


def make_figures(result: Result, *, map_step_deg: float = DEFAULT_MAP_STEP_DEG,
                 map_step_mm: float = DEFAULT_MAP_STEP_MM, progress: Progress = None
                 ) -> dict[str, Figure]:
    """The figures of a report, keyed by the names in ``FIGURES``."""
    out = {"maps": fig_maps(result, map_step_deg=map_step_deg, map_step_mm=map_step_mm,
                            progress=progress)}
    _say(progress, "drawing joint angles ...")
    out["joints"] = fig_joints(result)
    out["point_alpha_map"] = fig_point_alpha_map(result, map_step_deg=map_step_deg,
                                                 progress=progress)
    out["wrench"] = fig_wrench(result)
    _say(progress, "drawing 3D cell view ...")
    out["cell_3d"] = fig_cell_3d(result)
    return out


def figure_bytes(fig: Figure, fmt: str, *, dpi: int = 110) -> bytes:
    if fmt not in FORMATS:
        raise InputError(f"figure format must be one of {FORMATS}, got {fmt!r}")
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi, metadata={"Date": None} if fmt == "svg" else None)
    return buf.getvalue()


def save_figures(figures: dict[str, Figure], folder: str | Path,
                 formats: tuple[str, ...] = ("png", "svg")) -> list[Path]:
    """Write every figure as ``folder/<name>.<fmt>`` (atomically); returns the paths."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: figure folder does not exist")
    for fmt in formats:
        if fmt not in FORMATS:
            raise InputError(f"figure format must be one of {FORMATS}, got {fmt!r}")
    return [write_bytes_atomic(folder / f"{name}.{fmt}", figure_bytes(fig, fmt))
            for name, fig in figures.items() for fmt in formats]
