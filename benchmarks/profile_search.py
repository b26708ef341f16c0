"""Where the certified search spends its time and memory, on the curved path of tests/curvedjob.py.

Runs :func:`millpose.optimize.certified.certified_grid` once (the grid optimum, no refinement,
no wrist-sweep fallback) at the default 1 deg x 5 mm and prints the wall time, the time inside
the numba kernel (``evaluate_kernel`` wrapped with a timer) and outside it, the postures
evaluated against the exhaustive table, the peak RSS of the process, and with ``--profile`` the
functions of the search by their own time (cProfile). Run by hand::

    python benchmarks/profile_search.py --points 1000 --grouping shared --profile
    python benchmarks/profile_search.py --points 5000 --grouping point --max-alpha-step-deg 5
    python benchmarks/profile_search.py --points 1000 --no-collision   # the kernel without bodies
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "src"))

import numpy as np  # noqa: E402

from curvedjob import write_job  # noqa: E402
from millpose.config import load_job  # noqa: E402
from millpose.errormodel import evaluate  # noqa: E402
from millpose.optimize import certified  # noqa: E402
from millpose.optimize.problem import PostureProblem  # noqa: E402
from millpose.optimize.solve import Settings, _grids  # noqa: E402

kernel_module = sys.modules["millpose.errormodel.evaluate"].K


class _Timed:
    """The kernel with a stopwatch: seconds and postures of every call."""

    def __init__(self, kernel):
        self.kernel, self.seconds, self.postures, self.calls = kernel, 0.0, 0, 0

    def __call__(self, *args):
        t = time.perf_counter()
        out = self.kernel(*args)
        self.seconds += time.perf_counter() - t
        self.postures += args[-2].size  # alpha (B, n)
        self.calls += 1
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--grouping", choices=("shared", "edge", "point"), default="shared")
    ap.add_argument("--max-alpha-step-deg", type=float, default=None)
    ap.add_argument("--no-collision", action="store_true", help="the job without its collision check")
    ap.add_argument("--profile", action="store_true", help="print cProfile's top functions")
    args = ap.parse_args()
    job, search = load_job(write_job(Path(tempfile.mkdtemp()), args.points))
    if args.no_collision:
        job = job.replace(collision_check=False)
    step = None if args.max_alpha_step_deg is None else np.deg2rad(args.max_alpha_step_deg)
    problem = PostureProblem(job, args.grouping, search, step)
    alpha, rail = _grids(problem, Settings())
    evaluate(job, alpha[:2, None, None], rail[None, :2])  # load the kernel before the clock starts
    timed = _Timed(kernel_module.evaluate_kernel)
    kernel_module.evaluate_kernel = timed
    prof = cProfile.Profile() if args.profile else None
    t = time.perf_counter()
    if prof:
        prof.enable()
    obj, _, l, _, _, s = certified.certified_grid(problem, alpha, rail)
    if prof:
        prof.disable()
    wall = time.perf_counter() - t
    info = s.info
    print(f"{args.points} points, {args.grouping}, max step {args.max_alpha_step_deg} deg, collision "
          f"{'off' if args.no_collision else 'on'}: grid optimum {obj:.9f} mm at rail index {l}")
    print(f"wall {wall:.1f} s, kernel {timed.seconds:.1f} s ({timed.calls} calls, "
          f"{timed.postures / max(timed.seconds, 1e-9) / 1e6:.2f} M postures/s), outside the kernel "
          f"{wall - timed.seconds:.1f} s")
    print(f"evaluations {info.evaluations / 1e6:.2f} M of {info.evaluations_exhaustive / 1e6:.2f} M "
          f"({info.evaluations / info.evaluations_exhaustive:.1%}); refined cells {info.refined_cells} of "
          f"{info.coarse_cells}; bound raised {info.bound_raised}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    if prof:
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    main()
