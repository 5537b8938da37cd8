"""``hopperflow clog``: clogging ensembles over a list of apertures, then figures, CSV and a report.

Runs :func:`hopperflow.clog.ensemble.run_ensemble` on a clog scenario (a scenario file with a
``[clog]`` table, see ``docs/clogging.md``), then :func:`hopperflow.clog.report.write_report`.
``--apertures``, ``--clogs``, ``--packings`` and ``--set KEY=VALUE`` change the scenario;
``--resume`` goes on in a folder that holds a started ensemble of the same scenario (finished
members are skipped); ``--report-only`` rewrites the report from what is there.

Exit status: 0 when done; 2 for bad input (one line naming the field and what is allowed).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from hopperflow.clog import config

__all__ = ["add_parser", "main"]


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the ``clog`` subcommand."""
    p = subparsers.add_parser(
        "clog",
        help="clogging ensembles: avalanche sizes n(s), <s>(D), J(D), arches; figures and a report",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument(
        "scenario", help="clog scenario file (TOML with a [clog] table), e.g. examples/clog_small.toml"
    )
    p.add_argument("--out", default="runs/clog", help="output folder (default: %(default)s)")
    p.add_argument(
        "--apertures", type=float, nargs="+", metavar="R_F", help="aperture radii r_f [d] (clog.apertures)"
    )
    p.add_argument("--clogs", type=int, help="clogs per aperture (clog.clogs)")
    p.add_argument("--packings", type=int, help="independently poured packings per aperture (clog.packings)")
    p.add_argument(
        "--jobs", type=int, default=0, help="worker processes, one hopper each (default: the cores)"
    )
    p.add_argument("--resume", action="store_true", help="go on with a started ensemble in --out")
    p.add_argument("--report-only", action="store_true", help="only rewrite the report from --out")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help='change a field (TOML value), e.g. clog.restart="kick" or law.k_n=2e3; repeatable',
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=main)


def load_with_changes(args: argparse.Namespace) -> config.ClogScenario:
    from hopperflow.run_cmd import parse_sets

    cs = config.load(args.scenario)
    changes: dict[str, Any] = parse_sets(args.set)
    if args.apertures:
        changes["clog.apertures"] = list(args.apertures)
    if args.clogs is not None:
        changes["clog.clogs"] = args.clogs
    if args.packings is not None:
        changes["clog.packings"] = args.packings
    return cs.updated(changes) if changes else cs


def main(args: argparse.Namespace) -> int:
    cs = load_with_changes(args)
    from hopperflow.clog.ensemble import run_ensemble
    from hopperflow.clog.report import write_report

    out = Path(args.out)

    def say(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    cost: dict[str, Any] | None = None
    if args.report_only and (out / "scenario.toml").exists():
        cs = config.load(out / "scenario.toml")  # the scenario the folder was run with
    if not args.report_only:
        t0 = time.perf_counter()
        summary = run_ensemble(cs, out, jobs=args.jobs, resume=args.resume, progress=say)
        wall = time.perf_counter() - t0
        n = max(summary["clogs"] + summary["vibrated_clogs"], 1)
        cost = {
            "wall-clock s of this command": wall,
            "processes": summary["jobs"],
            "process-s pouring (this command; one engine thread each)": summary["pour_cpu_s"],
            "process-s in members (this command)": summary["member_cpu_s"],
            "clogs in the folder": summary["clogs"],
            "vibrated clogs in the folder": summary["vibrated_clogs"],
            "process-s per clog (members run by this command / clogs in the folder, vibrated included)": summary[
                "member_cpu_s"
            ]
            / n,
        }
    path = write_report(out, cs, cost=cost)
    say(f"report: {path}")
    return 0
