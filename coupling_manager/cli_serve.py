"""``pdfe serve KIND --case CASE --bind ENDPOINT``: serve one solver over ZeroMQ.

Solver kinds come from the ``pdfe.solvers`` entry-point group (``fe`` and ``pd`` built in); a
third-party package adds its own with ``[project.entry-points."pdfe.solvers"] mykind =
"mypkg:build"`` where ``build(case, role) -> Solver``. The first line printed on stdout is
``PDFE-SERVING <endpoint>`` (the actual endpoint when the port is ``*``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from importlib.metadata import entry_points


def solver_builders() -> dict:
    """Registered solver kinds: name -> entry point (loaded on use)."""
    return {ep.name: ep for ep in entry_points(group="pdfe.solvers")}


def build_solver(kind: str, case, role: str):
    """Construct a registered solver kind for ``case`` in ``role`` ('reference' or 'schwarz')."""
    eps = solver_builders()
    if kind not in eps:
        raise ValueError(f"solver kind {kind!r} is not registered in 'pdfe.solvers'; registered: {', '.join(sorted(eps))}")
    return eps[kind].load()(case, role)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="serve one solver (fe, pd or a plug-in kind) over ZeroMQ")
    p.add_argument("kind", help="solver kind from the pdfe.solvers entry points (fe, pd, ...)")
    p.add_argument("--case", default=None, help="case name, TOML file or result directory")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--role", choices=("schwarz", "reference"), default="schwarz", help="which part of the bar to hold")
    p.add_argument("--bind", default="tcp://127.0.0.1:*", help="endpoint to bind (loopback by default; ipc:// works too)")
    p.add_argument("--parent-pid", type=int, default=None, help="exit when this process is gone (set by the manager)")
    p.add_argument("--cpu", type=int, default=None, help="pin this process (and its ZeroMQ I/O thread) to one CPU")
    p.set_defaults(func=_cmd_serve)


def _cmd_serve(args: argparse.Namespace) -> int:
    from cases.loader import load_case
    from solvers.server import SolverServer

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(name)s %(levelname)s %(message)s")
    if args.cpu is not None:  # before the ZeroMQ context exists, so its I/O thread inherits it
        import os

        os.sched_setaffinity(0, {args.cpu})
    case = load_case(args.case, args.overrides)
    solver = build_solver(args.kind, case, args.role)
    server = SolverServer(solver, bind=args.bind, parent_pid=args.parent_pid)
    print(f"PDFE-SERVING {server.endpoint}", flush=True)
    server.serve_forever()
    return 0
