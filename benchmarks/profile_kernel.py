"""Where the evaluation kernel's time goes: the kernel's stages, cumulatively, one run.

numba's JIT code carries no symbols that perf or callgrind can attribute, so this profiles by
ablation: kernels that run the first k stages of ``errormodel/_kernel.py``'s per-posture body
(the same compiled helpers, the same inputs, the same chunked ``prange`` driver), on the paper
grid at 1 deg x 10 mm (360 x 131 x 62 = 2.9 M postures), each timed as the median of
``--repeats`` calls after a compiling call. The difference between two rows is the cost of the
stage added; the last rows are the real kernel with row sums (``evaluate_summary``, what a map
uses) and with per-point outputs (what the search uses). Run by hand::

    python benchmarks/profile_kernel.py [--repeats 5] [--threads N]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numba
import numpy as np
from numba import njit, prange

from millpose.config import load_preset
from millpose.errormodel import evaluate_summary
from millpose.errormodel.evaluate import _robot_inputs, _run, _scene
from millpose.robot.kernels import (
    attached_jacobian,
    fit_limits,
    fk_frames_cs,
    ik_branch,
    ik_scratch,
    pose_with_alpha,
    rotvec_rel,
)

STAGES = ("tool pose (eq. 4) + cos/sin alpha", "+ IK (OPW, one branch)", "+ joint limits, |q5|",
          "+ nominal FK (6 frames)", "+ actual FK (6 frames)", "+ a_q (relative rotation, eq. 8)",
          "+ a_k (Jacobian, K^-1, eqs. 9-11)")


@njit(cache=False)
def _stages(start, stop, level, nominal, actual, geometry, limits, terms, scene, cfx, lidx, alpha):
    n = alpha.shape[1]
    T_tool_flange, r_tcp = scene.T_tool_flange, scene.p_flange_tcp
    T_base_flange, W, q = np.empty((4, 4)), np.empty((4, 4)), np.empty(6)
    s = ik_scratch()
    cth_a, sth_a = np.empty(6), np.empty(6)
    frames, frames_act = np.empty((6, 4, 4)), np.empty((6, 4, 4))
    M, dl, pn = np.empty((3, 3)), np.empty(3), np.empty(3)
    Jv, Jw = np.empty((3, 6)), np.empty((3, 6))
    acc = 0.0
    a_prev, ca, sa = math.nan, 1.0, 0.0
    for flat in range(start, stop):
        b = flat // n
        i = flat - b * n
        if alpha[b, i] != a_prev:  # as the kernel: cos/sin once along a row of one alpha
            a_prev = alpha[b, i]
            ca, sa = math.cos(a_prev), math.sin(a_prev)
        pose_with_alpha(scene.T_base_cl[lidx[b], i], ca, sa, T_tool_flange, W, T_base_flange)
        acc += T_base_flange[0, 3]
        if level < 2:
            continue
        ok = ik_branch(nominal, geometry, T_base_flange, cfx, q, s)
        acc += q[0] + ok
        if level < 3:
            continue
        acc += fit_limits(q, limits) + (abs(q[4]) < 0.1)
        if level < 4:
            continue
        fk_frames_cs(nominal, s.cth, s.sth, frames)
        acc += frames[5, 0, 3]
        if level < 5:
            continue
        for k in range(6):
            cth_a[k] = s.cth[k] * terms.cos_dtheta[k] - s.sth[k] * terms.sin_dtheta[k]
            sth_a[k] = s.sth[k] * terms.cos_dtheta[k] + s.cth[k] * terms.sin_dtheta[k]
        fk_frames_cs(actual, cth_a, sth_a, frames_act)
        acc += frames_act[5, 0, 3]
        if level < 6:
            continue
        rotvec_rel(frames[5], frames_act[5], M, dl)
        acc += dl[0]
        if level < 7:
            continue
        Fn = frames[5]
        for k in range(3):
            pn[k] = Fn[k, 0] * r_tcp[0] + Fn[k, 1] * r_tcp[1] + Fn[k, 2] * r_tcp[2] + Fn[k, 3]
        attached_jacobian(frames, nominal.sign, terms.actuated_coupled, pn, Jv, Jw)
        w = scene.wrench_cl[i]
        for j in range(6):
            tau = Jv[0, j] * w[0] + Jv[1, j] * w[1] + Jv[2, j] * w[2]
            acc += tau * terms.k_inv[j] * Jv[0, j]
    return acc


@njit(cache=False, parallel=True)
def _driver(level, nominal, actual, geometry, limits, terms, scene, cfx, lidx, alpha):
    B, n = alpha.shape
    total = B * n
    n_chunks = min(total // 256 + 1, 512)
    acc = np.zeros(n_chunks)
    for c in prange(n_chunks):
        s, e = (total * c) // n_chunks, (total * (c + 1)) // n_chunks
        acc[c] = _stages(s, e, level, nominal, actual, geometry, limits, terms, scene, cfx, lidx, alpha)
    return acc.sum()


def _median(f, repeats: int) -> float:
    f()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _row(name: str, dt: float, total: int) -> None:
    print(f"{name:40s} {dt / total * 1e9:10.1f} {'':8s} {total / dt / 1e6:7.2f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    job = load_preset("paper")[0]
    alpha = np.deg2rad(np.arange(0.0, 360.0, 1.0))
    rails = np.arange(-900.0, 400.0 + 1e-9, 10.0)
    A = np.ascontiguousarray(np.broadcast_to(alpha[:, None, None], (alpha.size, rails.size, job.path.n))
                             .reshape(-1, job.path.n))
    lidx = np.repeat(np.arange(rails.size)[None, :], alpha.size, axis=0).ravel().astype(np.int64)
    nominal, actual, geometry, limits, terms, _ = _robot_inputs(job)
    scene = _scene(job, rails)
    total = A.size
    print(f"{total / 1e6:.2f} M postures, {numba.get_num_threads()} threads; median of {args.repeats}")
    print(f"{'stage':40s} {'ns/posture':>10s} {'added':>8s} {'M/s':>7s}")
    prev = 0.0
    for level, name in enumerate(STAGES, start=1):
        dt = _median(lambda lv=level: _driver(lv, nominal, actual, geometry, limits, terms, scene,
                                              job.configuration, lidx, A), args.repeats)
        ns = dt / total * 1e9
        print(f"{name:40s} {ns:10.1f} {ns - prev:8.1f} {total / dt / 1e6:7.2f}")
        prev = ns
    L = np.broadcast_to(rails[None, :], (alpha.size, rails.size))
    dt = _median(lambda: evaluate_summary(job, alpha[:, None, None], L), args.repeats)
    _row("kernel, row sums (evaluate_summary)", dt, total)
    ri = _robot_inputs(job)
    Lr = rails[lidx]
    chunk = 1 << 20

    def per_point() -> None:
        for s in range(0, A.shape[0], chunk // job.path.n):
            e = min(A.shape[0], s + chunk // job.path.n)
            _run(job, ri, A[s:e], Lr[s:e])

    dt = _median(per_point, args.repeats)
    _row("kernel, per-point outputs (the search)", dt, total)


if __name__ == "__main__":
    main()
