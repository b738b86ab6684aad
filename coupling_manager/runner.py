"""March a monolithic solver (a reference, Arlequin, Splice or any registered kind) to t_end."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from pdfe.cases.schema import Case
from pdfe.coupling_manager.recording import Progress, Recorder, StepClock
from pdfe.protocols.lifecycle import Solver
from pdfe.solvers.lumped import LumpedLinearSolver


@dataclass
class RunOutcome:
    """What a run loop hands back: the result arrays up to the last committed step, how it
    ended, method-specific metrics (``extra``), extra text files and the coupling zone (m)."""

    arrays: dict[str, np.ndarray]
    status: str = "ok"
    error: str | None = None
    extra: dict = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    zone: tuple[float, float] | None = None


def march(solver: Solver, clock: StepClock, chunk: int = 2000) -> None:
    """Step and commit ``solver`` to the clock's last step, reporting after each chunk and snapshot."""
    step, commit = solver.step, solver.commit
    n = clock.committed + 1
    while n <= clock.n_steps:
        m = clock.limit(n, chunk)
        for _ in range(m):
            step()
            commit()
        n += m
        clock.advanced(n - 1)


def _reserve(solver: Solver, case: Case) -> None:
    if isinstance(solver, LumpedLinearSolver):  # avoid re-allocating the history in long runs
        solver.history.reserve(case.n_steps + 1)


def run_monolithic(case: Case, solver: Solver, progress: Progress | None = None) -> dict[str, np.ndarray]:
    """Integrate ``solver`` to t_end and return the result arrays (raises on failure)."""
    _reserve(solver, case)
    rec = Recorder(case, [solver], [solver.describe()])
    march(solver, StepClock(rec, case.n_steps, progress))
    return rec.collect()


def run_solver(case: Case, solver: Solver, quiet: bool = True, desc: str = "run") -> RunOutcome:
    """Integrate to t_end; on an exception keep what was committed and say what went wrong."""
    _reserve(solver, case)
    info = solver.describe()
    rec = Recorder(case, [solver], [info])
    bar = Progress(case.n_steps, desc, quiet)
    clock = StepClock(rec, case.n_steps, bar)
    status, error = "ok", None
    t0 = time.perf_counter()
    try:
        march(solver, clock)
    except Exception as err:  # noqa: BLE001 - reported by the caller, results kept
        status = "failed"
        error = f"solver {info.name!r} at time step {solver.describe().step_index + 1}: {type(err).__name__}: {err}"
    finally:
        bar.close()
    extra = {"loop_seconds": time.perf_counter() - t0, "last_committed_step": solver.describe().step_index}
    return RunOutcome(rec.collect(), status, error, extra, zone=info.coupling_zone)
