"""``pdfe`` command line: a thin layer over the Python API (:mod:`pdfe`).

Subcommands: ``run`` (a case with one method), ``serve`` (one solver process), ``keys`` (CURVE
key pairs for solvers started by hand), ``conformance`` (check a solver against the protocol),
``study`` / ``plot`` / ``report`` (the paper's studies).
Exit codes: 0 success, 2 bad input (nothing written), 3 run failed (partial results written once
the run loop has started; an unexpected exception's traceback on stderr), 130 / 143 interrupted by
SIGINT / SIGTERM (results and a restart file written). Bad input is a ``CaseError`` or a
``ValueError`` from anywhere, or a ``KeyError`` from loading the case and handling the arguments; a
``KeyError`` raised inside the run is a failure like any other exception.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pdfe.protocols.lifecycle import SolverInfo

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 3


def _add_run(sub: argparse._SubParsersAction) -> None:
    from pdfe.cases.loader import BUILTIN, DEFAULT_CASE
    from pdfe.solvers.registry import methods

    p = sub.add_parser(
        "run",
        help="run a case with one method and write a result directory",
        epilog=f"built-in cases: {', '.join(BUILTIN)} (pdfe cases lists them, pdfe cases show NAME every key); "
        f"methods: {', '.join(methods())}",
    )
    p.add_argument(
        "case",
        nargs="?",
        default=None,
        help=f"a built-in case ({', '.join(BUILTIN)}; default {DEFAULT_CASE}), a .toml file or a result directory",
    )
    p.add_argument(
        "--method",
        choices=methods(),
        default=None,
        help="schwarz (default: an FE and a PD solver coupled), or one solver kind alone on the whole domain "
        "(fe, pd: the references; arlequin, splice: bars and plates, breaking plates too; zone: plates)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="result directory (default: results/<case>-<method> for a built-in case as shipped, "
        "results/<case>-<method>-<hash> when --set, an edited case file or a transport option changes the run)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace the result of an earlier run in --out")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a case value (repeatable)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar, no word on what each phase does")
    p.add_argument("--yes", action="store_true", help="start a run estimated to take more than an hour without asking")
    p.add_argument("-v", "--verbose", action="store_true", help="print the transport's counters too")
    p.add_argument(
        "--transport",
        choices=("zmq", "inproc"),
        default="zmq",
        help="Schwarz: solver processes over ZeroMQ or in-process objects",
    )
    p.add_argument(
        "--fe",
        dest="fe_endpoint",
        default=None,
        help="Schwarz: connect to an FE solver already serving at this endpoint",
    )
    p.add_argument(
        "--pd",
        dest="pd_endpoint",
        default=None,
        help="Schwarz: connect to a PD solver already serving at this endpoint",
    )
    p.add_argument(
        "--keys", default=None, metavar="DIR", help="Schwarz: CURVE keys of 'pdfe keys DIR' for --fe/--pd solvers"
    )
    p.add_argument("--fe-kind", default="fe", help="Schwarz: the registered solver kind to launch for the FE subdomain")
    p.add_argument("--pd-kind", default="pd", help="Schwarz: the registered solver kind to launch for the PD subdomain")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="N",
        help="write a restart file every N steps (default: every minute)",
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="DIR",
        help="continue the interrupted or failed run of result directory DIR",
    )
    p.add_argument(
        "--schwarz-mode",
        choices=("auto", "peer", "relay"),
        default="auto",
        help="Schwarz: 'peer' = explicit solvers exchange directly, 'relay' = the manager carries every iteration "
        "(per-step iterations.log); 'auto' picks peer when both solvers are explicit and relaxation is off",
    )
    p.add_argument(
        "--peer-link",
        choices=("auto", "shm", "ipc", "tcp"),
        default="auto",
        help="Schwarz peer mode: the solver-to-solver link ('auto': shared memory between solvers launched here, "
        "else ipc; TCP to solvers elsewhere)",
    )
    p.add_argument(
        "--relay-link",
        choices=("auto", "shm", "zmq"),
        default="auto",
        help="Schwarz relay mode: how the per-step requests reach each solver ('auto': a shared-memory control channel "
        "to each solver on this host offering control-shm, else its ZeroMQ socket)",
    )
    p.set_defaults(func=_cmd_run)


def _run_inputs(args: argparse.Namespace):
    """The case, ``overwrite`` and ``resume`` of ``pdfe run`` from its arguments (``--resume DIR``
    continues DIR's run, into DIR)."""
    from pdfe.cases.loader import load_case

    overwrite, resume = args.overwrite, None
    try:  # a key missing here (e.g. from a restart file) is bad input; anywhere later it is a failure
        if args.resume is not None:
            from pdfe.coupling_manager.checkpoint import load as load_checkpoint

            if args.case is not None or args.overrides:
                raise ValueError("--resume DIR continues the run of DIR with DIR/case.toml: give no CASE and no --set")
            if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
                raise ValueError("--resume DIR writes into DIR: give no other --out")
            args.case, args.out, overwrite, resume = str(args.resume), args.resume, True, args.resume
            args.method = args.method or load_checkpoint(Path(args.resume)).meta["method"]
        return load_case(args.case, args.overrides), overwrite, resume
    except KeyError as err:
        raise ValueError(f"missing key {err}") from err


def _cmd_run(args: argparse.Namespace) -> int:
    import time

    from pdfe.coupling_manager.api import DEFAULT_METHOD, RunFailed, run

    t0 = time.perf_counter()
    case, overwrite, resume = _run_inputs(args)
    method = args.method or DEFAULT_METHOD
    _check_duration(case, method, args.yes, args.quiet)
    transport = {
        "solvers": "inproc" if args.transport == "inproc" else "processes",
        "mode": args.schwarz_mode,
        "peer_link": args.peer_link,
        "relay_link": args.relay_link,
        "keys": args.keys,
    }
    options = {k: v for k, v in transport.items() if k != "keys"}  # what may change the result
    options.update(fe=args.fe_endpoint or args.fe_kind, pd=args.pd_endpoint or args.pd_kind)
    out = args.out or default_out(case, method, options if method == "schwarz" else {})
    try:
        result = run(
            case,
            method,
            fe=args.fe_endpoint or args.fe_kind,
            pd=args.pd_endpoint or args.pd_kind,
            transport=transport,
            out=out,
            overwrite=overwrite,
            quiet=args.quiet,
            checkpoint_every=args.checkpoint_every,
            resume=resume,
        )
    except RunFailed as err:
        print(f"pdfe run: run {'interrupted' if err.signum else 'failed'}: {err}", file=sys.stderr)
        return 128 + err.signum if err.signum else EXIT_RUN_FAILED
    from pdfe.summary import summary_lines

    print(f"{case.name} / {method}: results in {out} (every metric in {out}/metrics.json)")
    print("\n".join(summary_lines(result.metrics, args.verbose)))
    print(f"done in {time.perf_counter() - t0:.1f} s (start-up, references and writing included)")
    return 0


def _check_duration(case, method: str, yes: bool, quiet: bool) -> None:
    """Refuse (bad input) a run estimated longer than an hour unless ``--yes``; say the estimate of a
    run longer than a minute on stderr (not with ``--quiet``)."""
    from pdfe.cases.budget import ASK_ABOVE_SECONDS, format_seconds

    est = case.estimated_seconds(method)
    if est > ASK_ABOVE_SECONDS and not yes:
        pd_nodes, fe_nodes, _, _ = case.run_sizes()
        raise ValueError(
            f"this run would take about {format_seconds(est)} ({case.n_steps} steps of time.dt = {case.time.dt:g} s "
            f"to time.t_end = {case.time.t_end:g} s on about {pd_nodes:.3g} PD and {fe_nodes:.3g} FE nodes; "
            "estimated from the case's sizes): give --yes to start it, or coarsen pd.dx / fe.dx or shorten time.t_end"
        )
    if est > 60 and not quiet:
        print(f"pdfe run: the time stepping alone takes about {format_seconds(est)} (estimated)", file=sys.stderr)


#: the run options of ``pdfe run`` when none is given (a default result directory has no hash for them)
DEFAULT_RUN_OPTIONS = {
    "solvers": "processes",
    "mode": "auto",
    "peer_link": "auto",
    "relay_link": "auto",
    "fe": "fe",
    "pd": "pd",
}


def default_out(case, method: str, options: dict) -> Path:
    """The default result directory of a run: ``results/<case>-<method>`` for a built-in case as
    shipped with the default run options, else ``results/<case>-<method>-<h>`` with ``h`` the first
    8 hex digits of a sha256 over the resolved case and the options that differ from the defaults.

    So different runs never share a directory (``--set``, an edited case file, ``--transport``...)
    and the same run repeated lands in the same one (refused there unless ``--overwrite``)."""
    import hashlib
    import json

    from pdfe.cases.loader import BUILTIN, case_digest, load_case

    changed = {k: v for k, v in options.items() if DEFAULT_RUN_OPTIONS.get(k, object()) != v}
    digest = case_digest(case)
    if case.name in BUILTIN and not changed and case_digest(load_case(case.name)) == digest:
        return Path("results") / f"{case.name}-{method}"
    h = hashlib.sha256((digest + json.dumps(changed, sort_keys=True, default=str)).encode()).hexdigest()[:8]
    return Path("results") / f"{case.name}-{method}-{h}"


def _add_cases(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("cases", help="list the built-in cases, or show every key of one (pdfe cases show NAME)")
    p.add_argument("action", nargs="?", choices=("list", "show"), default="list")
    p.add_argument("name", nargs="?", default=None, help="show: a built-in case, a .toml file or a result directory")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.set_defaults(func=_cmd_cases)


def _cmd_cases(args: argparse.Namespace) -> int:
    from pdfe.cases.describe import case_rows, format_rows
    from pdfe.cases.loader import BUILTIN, DEFAULT_CASE, load_case

    if args.action == "list":
        width = max(len(n) for n in BUILTIN)
        for name in BUILTIN:
            c = load_case(name)
            mark = " (default)" if name == DEFAULT_CASE else ""
            print(f"{name:{width}s}  dim {c.dim}  {c.description}{mark}")
        print("\npdfe cases show NAME: every key with its value, meaning and allowed values (also docs/cases.md)")
        return 0
    if args.name is None:
        raise ValueError("pdfe cases show NAME: give a case name (pdfe cases lists them)")
    print(format_rows(case_rows(load_case(args.name, args.overrides))))
    return 0


def _add_serve(sub: argparse._SubParsersAction) -> None:
    from pdfe.serve import add_arguments, serve

    p = sub.add_parser("serve", help="serve one solver (fe, pd or a plug-in kind) over ZeroMQ")
    add_arguments(p)
    p.set_defaults(func=serve)


def _add_keys(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "keys", help="make CURVE key pairs for solvers started by hand (pdfe serve --keys DIR, pdfe run --keys DIR)"
    )
    p.add_argument("dir", type=Path, help="new directory (0700) for server.key(_secret) and client.key(_secret)")
    p.set_defaults(func=_cmd_keys)


def _cmd_keys(args: argparse.Namespace) -> int:
    from pdfe.protocols.transport.security import write_key_dir

    pub, _ = write_key_dir(args.dir)
    print(
        f"keys in {args.dir}: give the solver --keys {args.dir} and the manager --keys {args.dir}; "
        f"copy only what each side needs to another host (server.key_secret + client.key to the solver, "
        f"client.key_secret + server.key to the manager)"
    )
    return 0


def _add_conformance(sub: argparse._SubParsersAction) -> None:
    from pdfe.protocols.tools.conformance import add_arguments

    p = sub.add_parser(
        "conformance", help="check a running solver against the protocol specification (docs/protocol.md)"
    )
    add_arguments(p)
    p.add_argument("--case", default=None, help="the case the solver serves: check its layers against the layout rules")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="case overrides (as the solver's)",
    )
    p.set_defaults(func=_cmd_conformance)


def _cmd_conformance(args: argparse.Namespace) -> int:
    from pdfe.protocols.tools.conformance import command

    layout = None
    if args.case is not None:
        from pdfe.cases.loader import load_case

        layout = layout_check(load_case(args.case, args.overrides))
    return command(args, layout)


def layout_check(case) -> Callable[[SolverInfo], str]:
    """The conformance kit's check of a Schwarz solver's layers for the bar ``case``: its first input
    and output layer hold the nodes that docs/protocol.md section 6 implies (FE or PD from its
    subdomains), coordinates within 1e-9 L (m)."""
    import numpy as np

    from pdfe.solvers.bar.grids import fe_lattice, pd_lattice
    from pdfe.solvers.bar.partition import schwarz_layout

    def check(info: SolverInfo) -> str:
        models = {sd.model for sd in info.subdomains.values()}
        assert len(models) == 1, f"a Schwarz solver holds one model, its subdomains are {models}"
        model = models.pop()
        lay = schwarz_layout(case)
        if model == "fe":
            x = fe_lattice(case)
            want = {"input": x[lay.fe_input], "output": x[lay.fe_output]}
        else:
            x = pd_lattice(case)[lay.pd_first_node :]
            want = {"input": x[lay.pd_input], "output": x[lay.pd_output]}
        tol = 1e-9 * case.geometry.L
        for role in ("input", "output"):
            name = info.layer_names(role)[0]
            got = np.sort(info.layer_x(name)[:, 0])
            w = want[role]
            assert got.size == w.size and np.max(np.abs(got - w)) <= tol, (
                f"{role} layer {name!r}: {got.size} nodes {got.tolist()[:8]}..., "
                f"the case implies {w.size} nodes {w.tolist()[:8]}..."
            )
        return f"{model.upper()}: input {len(want['input'])} nodes, output {len(want['output'])} nodes as section 6"

    return check


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``pdfe`` with every subcommand."""
    from pdfe import __version__
    from pdfe.reproduction.cli import add_parser as add_reproduction

    parser = argparse.ArgumentParser(prog="pdfe", description="Peridynamics / finite element coupling framework")
    parser.add_argument("--version", action="version", version=f"pdfe {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_cases(sub)
    _add_serve(sub)
    _add_keys(sub)
    _add_conformance(sub)
    add_reproduction(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pdfe`` console script."""
    from pdfe.cases.errors import CaseError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CaseError, ValueError) as err:
        print(f"pdfe {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RuntimeError as err:  # e.g. a solver process that would not start
        print(f"pdfe {args.command}: failed: {err}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except Exception as err:  # noqa: BLE001 - a fault in the run, not in the input: say where
        traceback.print_exc(file=sys.stderr)
        print(f"pdfe {args.command}: failed: {type(err).__name__}: {err}", file=sys.stderr)
        return EXIT_RUN_FAILED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
