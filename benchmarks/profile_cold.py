"""Where the cold first run of ``millpose optimize --preset paper`` spends its time.

Runs the command in this process on an empty numba cache (a temporary ``NUMBA_CACHE_DIR``, unless
``--cache DIR`` names one to reuse) and prints, from numba's event API (``numba.core.event``):

* every compiled specialization: the function, its signature, inclusive and exclusive wall time
  (exclusive = minus the nested compiles of the functions it calls) and inclusive CPU time of
  the compiling thread (steadier than wall time on a shared machine);
* the compiler passes, exclusive of nested compiles, summed over all functions and per function;
* numba's LLVM time (its ``llvm_lock``: LLVM optimisation and machine-code generation);
* the phases of the run: imports, the command, of it compiling, and the rest.

Run by hand::

    python benchmarks/profile_cold.py                # cold: a fresh cache
    python benchmarks/profile_cold.py --passes 15    # more compiler passes
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class _Recorder:
    """Listeners of numba's compile, pass and LLVM-lock events."""

    def __init__(self):
        self.compiles: list[dict] = []
        self._stack: list[dict] = []
        self.passes: dict[str, float] = defaultdict(float)  # pass -> exclusive s
        self.by_func: dict[tuple[str, str], float] = defaultdict(float)  # (function, pass) -> s
        self._pass_stack: list[list[float]] = []  # [start, nested]
        self.llvm_s = 0.0
        self._llvm_t0 = 0.0

    def install(self) -> None:
        import numba.core.event as ev

        rec = self

        class Compiles(ev.Listener):
            def on_start(self, event):
                d = event.data["dispatcher"]
                rec._stack.append({"name": d.py_func.__qualname__,
                                   "args": ", ".join(str(a) for a in event.data["args"]),
                                   "t0": time.perf_counter(), "c0": time.thread_time(), "nested": 0.0,
                                   "depth": len(rec._stack)})

            def on_end(self, event):
                c = rec._stack.pop()
                c["incl"] = time.perf_counter() - c["t0"]
                c["cpu"] = time.thread_time() - c["c0"]
                c["excl"] = c["incl"] - c["nested"]
                if rec._stack:
                    rec._stack[-1]["nested"] += c["incl"]
                rec.compiles.append(c)

        class Passes(ev.Listener):
            def on_start(self, event):
                rec._pass_stack.append([time.perf_counter(), 0.0])

            def on_end(self, event):
                t0, nested = rec._pass_stack.pop()
                incl = time.perf_counter() - t0
                if rec._pass_stack:
                    rec._pass_stack[-1][1] += incl
                name = event.data["name"].split(" [")[0]
                rec.passes[name] += incl - nested
                rec.by_func[(event.data["qualname"], name)] += incl - nested

        class Llvm(ev.Listener):
            def on_start(self, event):
                rec._llvm_t0 = time.perf_counter()

            def on_end(self, event):
                rec.llvm_s += time.perf_counter() - rec._llvm_t0

        ev.register("numba:compile", Compiles())
        ev.register("numba:run_pass", Passes())
        ev.register("numba:llvm_lock", Llvm())

    def print_compiles(self) -> None:
        print(f"{len(self.compiles)} specializations compiled")
        print(f"{'function':40s} {'incl s':>7s} {'excl s':>7s} {'CPU s':>6s}  signature (CPU: inclusive)")
        for c in sorted(self.compiles, key=lambda c: -c["excl"]):
            sig = c["args"] if len(c["args"]) < 100 else c["args"][:97] + "..."
            name = "  " * c["depth"] + c["name"]
            print(f"{name:40s} {c['incl']:7.2f} {c['excl']:7.2f} {c['cpu']:6.2f}  ({sig})")
        counts: dict[str, int] = defaultdict(int)
        for c in self.compiles:
            counts[c["name"]] += 1
        print("specializations per function:", dict(sorted(counts.items(), key=lambda kv: -kv[1])))

    def print_passes(self, top: int) -> None:
        if top <= 0:
            return
        print("\ncompiler passes, exclusive of nested compiles, summed over all functions:")
        for name, s in sorted(self.passes.items(), key=lambda kv: -kv[1])[:top]:
            print(f"  {name:50s} {s:6.2f} s")
        print("(function, pass), exclusive:")
        for (fn, name), s in sorted(self.by_func.items(), key=lambda kv: -kv[1])[:top]:
            print(f"  {fn + ': ' + name:70s} {s:6.2f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=8, help="how many compiler passes to list (0: none)")
    ap.add_argument("--cache", metavar="DIR", help="a numba cache directory to use (default: a fresh one)")
    args = ap.parse_args()
    os.environ["NUMBA_CACHE_DIR"] = args.cache or tempfile.mkdtemp(prefix="numba-cold-")
    sys.path.insert(0, str(ROOT / "src"))
    t0 = time.perf_counter()
    rec = _Recorder()
    rec.install()
    from millpose.cli import main as cli_main

    t_import = time.perf_counter() - t0
    t1 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        cli_main(["optimize", "--preset", "paper", "--quiet"])
    t_cmd = time.perf_counter() - t1
    top = sum(c["incl"] for c in rec.compiles if c["depth"] == 0)
    top_cpu = sum(c["cpu"] for c in rec.compiles if c["depth"] == 0)
    print(f"numba cache {os.environ['NUMBA_CACHE_DIR']}: ", end="")
    rec.print_compiles()
    rec.print_passes(args.passes)
    print(f"LLVM (numba's llvm_lock, all compiles): {rec.llvm_s:.2f} s")
    print(f"imports {t_import:.2f} s; the command {t_cmd:.2f} s, of it compiling {top:.2f} s "
          f"(top-level compiles; {top_cpu:.2f} s CPU), the rest {t_cmd - top:.2f} s; total "
          f"{t_import + t_cmd:.2f} s, CPU {time.process_time():.2f} s")


if __name__ == "__main__":
    main()
