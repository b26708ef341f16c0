"""The certified search against the exhaustive table (today's method), side by side in one run.

Cases (``--cases``, comma-separated; all by default):

* ``shared``, ``edge``, ``point``, ``point5`` (per point with |d alpha| <= 5 deg): the curved
  path of tests/curvedjob.py (rail along y, tilted plane, touch-off a_q) with ``--points``
  points (5,000 by default) at the default 1 deg x 5 mm;
* ``paper_map``: the paper's 29 M-posture map (1 deg x 1 mm, shared alpha);
* ``auto``: ``--configuration auto`` on a 313-point path of the same kind against one
  configuration;
* ``cold``: the cold first run of ``millpose optimize --preset paper`` (a fresh numba cache).

Every run is a child process (``millpose.optimize.solve.optimize``, the grid optimum refined):
wall time, peak RSS (``resource.getrusage``) and the postures evaluated. ``--no-exhaustive``
skips the exhaustive runs (they dominate: about 15 min each at 5,000 points on 2 cores);
``--no-collision`` runs the curved job without its collision check (the kernel's collision
test then costs nothing). Run by hand::

    python benchmarks/bench_search.py                               # everything (about 2 h)
    python benchmarks/bench_search.py --cases shared,edge --points 1000
    python benchmarks/bench_search.py --cases point5 --no-exhaustive --no-collision
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = ("shared", "edge", "point", "point5", "paper_map", "auto", "cold")

_CASE = r"""
import json, resource, sys, tempfile, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import numpy as np
from curvedjob import write_job
from millpose.config import load_job, load_preset
from millpose.optimize.solve import Settings, optimize
kind, n, grouping, bound, exhaustive, cfg, res, collision = sys.argv[2:10]
if kind == "paper":
    job, search = load_preset("paper")
else:
    job, search = load_job(write_job(Path(tempfile.mkdtemp()), int(n)))
    job = job.replace(collision_check=collision == "1")
da, dl = (float(v) for v in res.split("x"))
s = Settings(grouping=grouping, max_alpha_step_deg=None if bound == "none" else float(bound),
             exhaustive=exhaustive == "1", configuration=cfg if cfg in ("auto", "job") else int(cfg),
             alpha_step_deg=da, rail_step_mm=dl, method="grid" if kind == "paper" else "exact")
try:  # load the kernels (a coarse grid may find nothing feasible: that is fine here)
    optimize(job, search, Settings(alpha_step_deg=90, rail_step_mm=1e4))
except Exception:
    pass
t = time.perf_counter()
r = optimize(job, search, s)
dt = time.perf_counter() - t
d = r.details()["search"]
print(json.dumps({"s": dt, "F": r.solution.objective_mm, "grid_F": r.solution.grid_objective_mm,
                  "cfg": r.job.configuration, "evals": d["evaluations_all_configurations"],
                  "table": d.get("evaluations_exhaustive"), "beaten": d["configurations_beaten"],
                  "rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def case(*args: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    out = subprocess.run([sys.executable, "-c", _CASE, str(ROOT / "tests"), *args], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


HEADER = (f"| {'case':<44} | {'method':<10} | {'wall s':>7} | {'peak RSS MB':>11} | {'postures M':>10} | "
          f"{'of table':>8} | {'F mm':>9} | same grid optimum |")


def row(label: str, method: str, r: dict, same: str = "", share: bool = True) -> None:
    """One line of the table; ``share``: the postures as a share of one configuration's table."""
    of = f"{r['evals'] / r['table']:.1%}" if r.get("table") and share else ""
    print(f"| {label:<44} | {method:<10} | {r['s']:>7.1f} | {r['rss_MB']:>11.0f} | "
          f"{r['evals'] / 1e6:>10.1f} | {of:>8} | {r['F']:>9.6f} | {same:<17} |", flush=True)


def side_by_side(label: str, args: tuple[str, ...], res: str, collision: str, exhaustive: bool) -> None:
    cert = case(*args, "0", "job", res, collision)
    row(label, "certified", cert)
    if exhaustive:
        full = case(*args, "1", "job", res, collision)
        same = abs(cert["grid_F"] - full["grid_F"]) < 1e-9 and cert["cfg"] == full["cfg"]
        row(label, "exhaustive", full, "yes" if same else "NO")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES),
                    help=f"comma-separated, of {', '.join(CASES)} (default: all)")
    ap.add_argument("--points", type=int, default=5000, help="CL points of the curved path")
    ap.add_argument("--no-exhaustive", action="store_true", help="only the certified search")
    ap.add_argument("--no-collision", action="store_true", help="the curved job without its collision check")
    args = ap.parse_args()
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        ap.error(f"unknown case(s) {unknown}; expected some of {', '.join(CASES)}")
    exhaustive = not args.no_exhaustive
    collision = "0" if args.no_collision else "1"
    n = str(args.points)
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the start; curved job collision "
          f"check {'off' if args.no_collision else 'on'}")
    print(HEADER)
    print("|" + "|".join("-" * (len(c)) for c in HEADER.split("|")[1:-1]) + "|")
    curved = {"shared": ("shared", "none"), "edge": ("edge", "none"), "point": ("point", "none"),
              "point5": ("point", "5")}
    for key in cases:
        if key in curved:
            grouping, bound = curved[key]
            label = f"{n} points, {grouping}{'' if bound == 'none' else ', alpha step <= 5 deg'}"
            side_by_side(label, ("curved", n, grouping, bound), "1x5", collision, exhaustive)
        elif key == "paper_map":
            side_by_side("paper map 1 deg x 1 mm (29 M postures), shared", ("paper", "62", "shared", "none"),
                         "1x1", "1", exhaustive)
        elif key == "auto":
            one = case("curved", "313", "shared", "none", "0", "job", "1x5", collision)
            row("313 points, shared, one configuration", "certified", one)
            auto = case("curved", "313", "shared", "none", "0", "auto", "1x5", collision)
            row(f"313 points, shared, auto ({auto['s'] / one['s']:.2f} x one)", "certified", auto,
                share=False)
            print(f"|   configurations beaten by the bound: {auto['beaten']}, chosen {auto['cfg']}")
            if exhaustive:
                full = case("curved", "313", "shared", "none", "1", "auto", "1x5", collision)
                same = abs(auto["F"] - full["F"]) < 1e-9 and auto["cfg"] == full["cfg"]
                row("313 points, shared, auto", "exhaustive", full, "yes" if same else "NO", share=False)
    print(f"load average {os.getloadavg()[0]:.1f} at the end", flush=True)
    if "cold" in cases:
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "NUMBA_CACHE_DIR": cache}
            for label in ("cold", "warm"):
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "millpose.cli", "optimize", "--preset", "paper",
                                "--quiet"], env=env, check=True, capture_output=True)
                dt = time.perf_counter() - t
                print(f"millpose optimize --preset paper, numba cache {label}: {dt:.1f} s")


if __name__ == "__main__":
    main()
