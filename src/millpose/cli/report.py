"""``millpose report``: the HTML report and figures of a result document."""

from __future__ import annotations

import argparse
from pathlib import Path

from millpose.cli.args import positive_float, progress_printer

EXAMPLE = "millpose report r.json --out report.html --figures-dir figs"


def _formats(text: str) -> list[str]:
    from millpose.report import FORMATS

    out = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"formats must be from {FORMATS}, got {text!r}")
    return out


def cmd_report(args) -> int:
    from millpose.exceptions import InputError
    from millpose.fileio import check_outputs
    from millpose.report import figures as F
    from millpose.report.html import write_report
    from millpose.results import read_result

    check_outputs([args.out], inputs=[args.result])  # before the work, not after it
    progress = progress_printer(args.quiet)
    result = read_result(args.result)
    if args.figures_dir is not None and not args.figures_dir.is_dir():
        raise InputError(f"--figures-dir {args.figures_dir}: folder does not exist")
    figs = F.make_figures(result, map_step_deg=args.map_step_deg, map_step_mm=args.map_step_mm,
                          progress=progress)
    if args.figures_dir is not None:
        if progress:
            progress(f"writing figures to {args.figures_dir} ...")
        for p in F.save_figures(figs, args.figures_dir, tuple(args.formats)):
            print(f"  wrote {p}")
    out = write_report(result, figs, args.out, source=args.result, progress=progress)
    print(f"  wrote {out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add this module's sub-commands to the parser."""
    from millpose.report import DEFAULT_MAP_STEP_DEG, DEFAULT_MAP_STEP_MM, FORMATS

    p = sub.add_parser(
        "report", help="HTML report and figures (paper Figs. 4-7) from a result document",
        description="Recompute the alpha x L maps, the per-point map and the joint angles of a "
                    "result document and write one self-contained HTML page.",
        epilog="example:\n  " + EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", type=Path, metavar="RESULT.json", help="a result document")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="the HTML page to write")
    p.add_argument("--figures-dir", type=Path, metavar="DIR",
                   help="also write every figure as a file into this (existing) folder")
    p.add_argument("--formats", type=_formats, default=["png", "svg"],
                   metavar="FMT[,FMT]", help=f"figure file formats for --figures-dir, of {FORMATS} "
                                             "(default png,svg)")
    p.add_argument("--map-step-deg", type=positive_float, default=DEFAULT_MAP_STEP_DEG, metavar="DEG",
                   help=f"alpha step of the maps [deg] (default {DEFAULT_MAP_STEP_DEG:g})")
    p.add_argument("--map-step-mm", type=positive_float, default=DEFAULT_MAP_STEP_MM, metavar="MM",
                   help=f"rail step of the alpha x L map [mm] (default {DEFAULT_MAP_STEP_MM:g})")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=cmd_report)
