"""``pdfe`` command line: run cases, serve solvers, and (later) studies and plots.

Exit codes: 0 success, 2 bad input (nothing written), 3 run failed (partial results written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cases.loader import DEFAULT_CASE, CaseError, load_case

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 3


def _add_run(sub: argparse._SubParsersAction) -> None:
    from coupling_manager.runner import METHODS

    p = sub.add_parser("run", help="run a case with one method and write a result directory")
    p.add_argument("case", nargs="?", default=None, help=f"built-in case name, a .toml file or a result directory (default: {DEFAULT_CASE})")
    p.add_argument("--method", choices=METHODS, default=None, help="fe | pd | schwarz | arlequin | splice (default: the best available)")
    p.add_argument("--out", type=Path, default=None, help="result directory (default: results/<case>-<method>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a case value (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--transport", choices=("zmq", "inproc"), default="zmq", help="Schwarz: solver processes over ZeroMQ or in-process objects")
    p.add_argument("--fe", dest="fe_endpoint", default=None, help="Schwarz: connect to an FE solver already serving at this endpoint")
    p.add_argument("--pd", dest="pd_endpoint", default=None, help="Schwarz: connect to a PD solver already serving at this endpoint")
    p.add_argument(
        "--schwarz-mode", choices=("auto", "peer", "relay"), default="auto",
        help="Schwarz: 'peer' = explicit solvers exchange directly, 'relay' = the manager carries every iteration "
        "(per-step iterations.log); 'auto' picks peer when both solvers are explicit and relaxation is off",
    )
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from coupling_manager.runner import RunFailed, RunOptions, default_method, run_case

    case = load_case(args.case, args.overrides)
    method = args.method or default_method()
    out = args.out or Path("results") / f"{case.name}-{method}"
    extra = {} if args.schwarz_mode == "auto" else {"schwarz_mode": args.schwarz_mode}
    opts = RunOptions(quiet=args.quiet, transport=args.transport, fe_endpoint=args.fe_endpoint, pd_endpoint=args.pd_endpoint, extra=extra)
    try:
        metrics = run_case(case, method, out, opts)
    except RunFailed as err:
        print(f"pdfe run: run failed: {err}", file=sys.stderr)
        return EXIT_RUN_FAILED
    shown = {k: v for k, v in metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    print(f"{case.name} / {method}: results in {out}")
    for k in sorted(shown):
        print(f"  {k:40s} {shown[k]:.6g}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``pdfe`` with every available subcommand."""
    parser = argparse.ArgumentParser(prog="pdfe", description="Peridynamics / finite element coupling framework")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    for mod in ("coupling_manager.cli_serve", "coupling_manager.cli_study"):
        try:
            m = __import__(mod, fromlist=["add_parser"])
        except ImportError:
            continue
        m.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pdfe`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CaseError, ValueError, KeyError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"pdfe {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RuntimeError as err:  # e.g. a solver process that would not start
        print(f"pdfe {args.command}: failed: {err}", file=sys.stderr)
        return EXIT_RUN_FAILED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
