"""The Python API of a run: ``run(case, method, ...) -> Result``, results in memory.

The command line (``pdfe run``) is a thin layer over :func:`run`; a study runs it in worker
processes. Nothing is written unless ``out`` is given.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from pdfe.cases.base import CaseBase
from pdfe.cases.loader import load_case
from pdfe.coupling_manager import checkpoint as ckpt
from pdfe.coupling_manager.launch import solver_endpoints, solver_sides
from pdfe.coupling_manager.layouts import layout_of
from pdfe.coupling_manager.metrics import result_from
from pdfe.coupling_manager.phases import phase, speaking
from pdfe.coupling_manager.recording import LogCapture, RunControl
from pdfe.coupling_manager.results import (
    Result,
    check_output_dir,
    prepare_output_dir,
    write_result_dir,
    write_running_marker,
)
from pdfe.coupling_manager.runner import RunOutcome, run_solver
from pdfe.coupling_manager.schwarz import Schwarz
from pdfe.protocols.lifecycle import Solver
from pdfe.protocols.transport.endpoint import Endpoint
from pdfe.protocols.transport.options import TransportOptions
from pdfe.solvers.registry import build_solver, check_method

log = logging.getLogger("pdfe")

DEFAULT_METHOD = "schwarz"


class RunFailed(RuntimeError):
    """A run stopped early; ``result`` holds everything up to the last step both solvers committed,
    ``signum`` the signal that interrupted it (None for a failure)."""

    def __init__(self, message: str, result: Result, signum: int | None = None):
        super().__init__(message)
        self.result, self.signum = result, signum


class _Output:
    """The result directory: checked (:meth:`check`) once the case has been checked by building its
    solvers, before computing, so that a bad case is reported as such and not as a taken directory;
    created (an earlier run's files removed with ``overwrite``, but never the restart file a resumed run
    continues from) at the first write, i.e. a checkpoint or the final result, which begins with
    ``case.toml`` and a marked ``metrics.json`` (``status = "running"``): a run stopped by anything after its
    first restart file can be resumed."""

    def __init__(self, out: Path | None, overwrite: bool, case: CaseBase, method: str, resuming: bool = False):
        self.path = Path(out) if out is not None else None
        self.overwrite, self._ready, self._checked = overwrite, False, False
        self.case, self.method, self.keep = case, method, (ckpt.FILE,) if resuming else ()

    def check(self) -> None:
        if self.path is not None and not self._checked:
            self.path = check_output_dir(self.path, self.overwrite)
            self._checked = True

    def ensure(self) -> Path:
        if not self._ready:
            self.check()
            prepare_output_dir(self.path, self.overwrite, self.keep)
            also = [ckpt.FILE] if (self.path / ckpt.FILE).is_file() else []
            write_running_marker(self.path, self.case, self.method, also)
            self._ready = True
        return self.path


@contextlib.contextmanager
def stop_on_signals(control: RunControl) -> Iterator[None]:
    """SIGINT and SIGTERM ask ``control`` to stop at the next step boundary (main thread only); a
    repeated signal (an impatient second Ctrl-C) changes nothing: the stop is under way, the results
    and a restart file are still written (a solver that hangs meanwhile is reported by its timeout)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}

    def handler(signum, frame):
        if control.stop_signal is not None:
            log.warning("%s again: the run is stopping at the next step boundary", signal.Signals(signum).name)
            return
        control.request_stop(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def run(
    case: CaseBase | str | Path,
    method: str | None = None,
    *,
    fe: Solver | Endpoint | str | None = None,
    pd: Solver | Endpoint | str | None = None,
    transport: TransportOptions | dict | None = None,
    out: str | Path | None = None,
    overwrite: bool = False,
    quiet: bool = True,
    checkpoint_every: int | None = None,
    resume: str | Path | None = None,
) -> Result:
    """Run ``case`` (a case object, a built-in name or a TOML path) with ``method``; the :class:`Result` in memory.

    Methods: every registered solver kind run alone (``fe``, ``pd``, ``arlequin``, ``splice``,
    ``zone``, ...) or ``schwarz`` (the default: two solvers coupled). For Schwarz, ``fe`` and ``pd``
    each are a :class:`~pdfe.protocols.lifecycle.Solver` object, an endpoint object, the endpoint
    string of a solver started elsewhere (``tcp://host:port``, ``ipc://...``; CURVE keys in
    ``transport.keys``), or the registered solver kind to launch or build (default ``"fe"`` and
    ``"pd"``). ``transport`` (:class:`~pdfe.protocols.transport.options.TransportOptions`, or a
    dict of its fields; default: :meth:`~.TransportOptions.from_env`) says whether the solvers are
    processes (default) or objects in this process, the Schwarz data path and its links;
    ``metrics["peer_link"]`` / ``metrics["relay_link"]`` say which links carried the data.

    With ``out`` the result directory is checked before anything is computed and written at the
    end (``overwrite`` replaces an earlier run's), and restart files go there (every
    ``checkpoint_every`` steps, else every minute, and at an interruption); ``resume`` continues
    the run of such a directory. SIGINT / SIGTERM stop the run at the next step boundary. Input
    errors raise ValueError before anything runs; a failure or an interruption raises
    :class:`RunFailed` carrying the partial result (written to ``out`` too).
    """
    case = case if isinstance(case, CaseBase) else load_case(case)
    method = check_method(method or DEFAULT_METHOD)
    options = TransportOptions.of(transport)
    if checkpoint_every is not None and not 1 <= checkpoint_every <= case.n_steps:
        raise ValueError(f"--checkpoint-every {checkpoint_every}: give a number of steps in 1..{case.n_steps}")
    output = _Output(out, overwrite, case, method, resuming=resume is not None)
    control = RunControl(checkpoint_every)
    t0 = time.perf_counter()
    with LogCapture() as cap, stop_on_signals(control), speaking(not quiet):
        _log_case(case, method)
        cp = _load_resume(resume, case, method)
        if method == "schwarz":
            outcome = _run_schwarz(case, {"fe": fe, "pd": pd}, options, quiet, control, output, cp)
        else:
            with phase(f"building the {method} solver (grids, stiffness, critical time step)"):
                solver = build_solver(method, case, "reference")  # input errors raise here, before any write
            output.check()
            info = solver.describe()
            log.info("solver %s: %d nodes, dt_critical = %.6g s", info.name, info.n_nodes, info.dt_critical)
            outcome = run_solver(case, solver, method, quiet, control, _CheckpointDir(output), cp)
        if outcome.status != "ok":
            log.error("run %s: %s", outcome.status, outcome.error)
        with phase("computing the metrics"):
            result = result_from(case, method, outcome, "", time.perf_counter() - t0)
        result.metrics["wall_seconds"] = time.perf_counter() - t0  # everything so far, the references included
        result.metrics["pdfe_version"] = _version()
        if cp is not None:
            result.metrics["resumed_from_step"] = cp.step
        result.metrics["checkpoints_written"] = control.checkpoints
        log.info(
            "done in %.3f s: %s",
            result.metrics["wall_seconds"],
            {k: v for k, v in result.metrics.items() if isinstance(v, (int, float))},
        )
    result.log = cap.text
    if output.path is not None:
        also = [ckpt.FILE] if (output.path / ckpt.FILE).is_file() else []
        with speaking(not quiet), phase(f"writing {output.path}"):
            write_result_dir(output.ensure(), case, result.arrays, result.metrics, result.log, result.files, also)
    if result.status != "ok":
        where = f"; results up to the last committed step are in {output.path}" if output.path is not None else ""
        resume_hint = (
            f" (continue with: pdfe run --resume {output.path})"
            if output.path is not None
            and (output.path / ckpt.FILE).is_file()
            and result.status != "damage_at_interface"  # refused by --resume: the crack reached the coupling zone
            else ""
        )
        raise RunFailed(f"{result.metrics.get('error')}{where}{resume_hint}", result, outcome.signum)
    return result


def _version() -> str:
    """The installed pdfe's version (its package metadata; this layer does not import the user layer)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pdfe")
    except PackageNotFoundError:  # pragma: no cover - run from a tree that was never installed
        return "unknown"


class _CheckpointDir:
    """Where a run loop writes its restart file: the result directory, created on first use."""

    def __init__(self, output: _Output):
        self.output = output

    def __fspath__(self) -> str:
        return str(self.output.ensure())

    def __truediv__(self, name: str) -> Path:
        return self.output.ensure() / name

    def __bool__(self) -> bool:
        return self.output.path is not None


def _load_resume(resume, case: CaseBase, method: str) -> ckpt.Checkpoint | None:
    """The checkpoint to continue from, checked against the case and the method."""
    if resume is None:
        return None
    cp = ckpt.load(Path(resume))
    from pdfe.cases.loader import case_digest

    if cp.meta.get("method") != method:
        raise ValueError(f"--resume {resume}: the checkpoint is of method {cp.meta.get('method')!r}, not {method!r}")
    if cp.meta.get("case_digest") != case_digest(case):
        raise ValueError(
            f"--resume {resume}: the checkpoint belongs to another case "
            "(resume with the result directory's own case.toml)"
        )
    from pdfe.coupling_manager.recording import snapshot_steps

    # the solvers' own steps at the checkpoint's: the FE steps once per window when subcycling (Schwarz._own_step)
    own = [cp.step // case.schwarz.fe_substeps, cp.step] if method == "schwarz" else [cp.step]
    ckpt.check_fits(Path(resume), cp, case.n_steps, own, snapshot_steps(case))
    if method == "schwarz" and getattr(case.schwarz, "adaptive", False):  # the moves, before anything is launched
        from pdfe.coupling_manager.adaptive_restart import moves_of

        try:
            moves_of(cp, case)
        except ValueError as err:
            raise ValueError(f"--resume {str(resume)!r}: {err}") from None
    log.info("resuming from the checkpoint of step %d in %s", cp.step, resume)
    return cp


def _log_case(case: CaseBase, method: str) -> None:
    log.info(
        "case %s, method %s, %d steps of dt = %.6g s to t_end = %.6g s",
        case.name,
        method,
        case.n_steps,
        case.time.dt,
        case.time.t_end,
    )
    for sec, dx_adj in (("fe", case.fe_dx), ("pd", case.pd_dx)):
        given = getattr(case, sec).dx
        if abs(dx_adj - given) > 1e-12 * given:
            log.info("%s.dx adjusted from %.6g m to %.9g m so that L is a whole number of cells", sec, given, dx_adj)


def _run_schwarz(
    case: CaseBase,
    given: dict,
    options: TransportOptions,
    quiet: bool,
    control: RunControl,
    output: _Output,
    cp: ckpt.Checkpoint | None,
) -> RunOutcome:
    """Couple the FE and PD solvers of ``given`` (objects, endpoints, endpoint strings or kinds) by Schwarz."""
    layout_of(case).check_schwarz(case)  # a bad layout is an input error: say so here, not from a child process
    out = _CheckpointDir(output) if output.path is not None else None
    t_setup = time.perf_counter()  # launch, handshake and link set-up: everything before the loop
    starting = phase("starting the FE and PD solvers (building their grids, critical time steps, links)").start()
    try:
        sides = solver_sides(given, case)
        with solver_endpoints(case, sides, options) as (fe_ep, pd_ep, launched):
            coupling = Schwarz(fe_ep, pd_ep, case, transport=options, log=log)
            starting.stop()
            output.check()  # the solvers accepted the case: now the result directory
            if cp is not None:
                coupling.resume_from(cp)
            outcome = coupling.loop(quiet, control, out)
            outcome.extra["setup_seconds"] = time.perf_counter() - t_setup - outcome.extra["loop_seconds"]
            if coupling.failed is not None:  # the other solver may be mid-run, waiting for its dead peer: stop both
                launched.failed.update(la.name for la in launched)
            return outcome
    finally:
        starting.stop()
