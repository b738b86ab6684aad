"""March a monolithic solver (a reference, Arlequin, Splice or any registered kind) to t_end."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pdfe.cases.base import CaseBase
from pdfe.cases.loader import case_digest
from pdfe.coupling_manager import checkpoint as ckpt
from pdfe.coupling_manager.crack_metrics import DamageAtInterface
from pdfe.coupling_manager.recording import Progress, Recorder, RunControl, RunInterrupted, StepClock
from pdfe.coupling_manager.stability import (
    RunUnstable,
    first_unstable_row,
    initial_energy,
    keep_before,
    last_row_guard,
)
from pdfe.protocols.lifecycle import Checkpointing, Solver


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
    signum: int | None = None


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


def _reserve(solver: Solver, case: CaseBase) -> None:
    """Tell the solver how many commits are coming (``Solver.reserve_history``, an optional hook)."""
    solver.reserve_history(case.n_steps + 1 - solver.committed_step())


def run_monolithic(case: CaseBase, solver: Solver, progress: Progress | None = None) -> dict[str, np.ndarray]:
    """Integrate ``solver`` to t_end and return the result arrays (raises on failure)."""
    _reserve(solver, case)
    rec = Recorder(case, [solver], [solver.describe()])
    march(solver, StepClock(rec, case.n_steps, progress))
    return rec.collect()


def _full_history(solver: Solver, resume: ckpt.Checkpoint | None) -> dict[str, np.ndarray]:
    """The solver's rows from step 0: a resumed run's earlier rows come from its checkpoint."""
    if resume is None:
        return solver.probe_history(0)
    h = solver.probe_history(resume.step + 1)
    return {k: np.concatenate([resume.histories[0][k], h[k]]) for k in h}


def _checkpoint_writer(case: CaseBase, method: str, solver: Solver, rec: Recorder, out: Path, resume):
    if not isinstance(solver, Checkpointing):
        return None

    def write(step: int) -> None:
        meta = {"method": method, "mode": "monolithic", "step": step, "case_digest": case_digest(case), "solvers": 1}
        ckpt.save(
            out,
            ckpt.Checkpoint(
                meta,
                [solver.export_state()],
                [_full_history(solver, resume)],
                rec.snaps,
                rec.actual,
                recorder=rec.extra_state(),
            ),
        )

    return write


def run_solver(
    case: CaseBase,
    solver: Solver,
    method: str,
    quiet: bool = True,
    control: RunControl | None = None,
    out: Path | None = None,
    resume: ckpt.Checkpoint | None = None,
) -> RunOutcome:
    """Integrate to t_end; on an exception or a stop request keep what was committed and say why.

    With ``out`` and a checkpointing solver, ``control`` makes it write restart files there;
    ``resume`` continues from one (the solver is brought to its state first).
    """
    info = solver.describe()
    rec = Recorder(case, [solver], [info])
    if rec.cracks is not None and method not in ("pd", "fe") and info.coupling_zone is not None:
        rec.cracks.zone = info.coupling_zone  # a coupled fracture run (arlequin, splice): damage near the zone stops it
    if resume is not None:
        solver.import_state(resume.states[0])
        rec.restore(resume.snaps, resume.snap_actual, resume.step, resume.recorder)
    _reserve(solver, case)
    if control is not None and out:  # an in-memory run (api's _CheckpointDir without a path is falsy) writes none
        control.writer = _checkpoint_writer(case, method, solver, rec, out, resume)
    bar = Progress(case.n_steps, f"{case.name}/{method}", quiet)
    e0 = initial_energy([resume.histories[0] if resume is not None else solver.probe_history(0)])
    guard = last_row_guard(case, lambda: [np.array(solver.last_row(), dtype=float)], [info.name], e0)
    clock = StepClock(rec, case.n_steps, bar, control, first=solver.committed_step(), guard=guard)
    status, error, signum = "ok", None, None
    t0 = time.perf_counter()
    try:
        guard(solver.committed_step())  # an initial state that is not finite already
        march(solver, clock)
    except RunInterrupted as err:
        status, error, signum = "interrupted", str(err), err.signum
    except RunUnstable:
        status = "unstable"  # the first unstable row is found below, within the chunk
    except DamageAtInterface as err:  # the sample's step is committed: every row kept
        status, error = "damage_at_interface", str(err)
    except Exception as err:  # noqa: BLE001 - reported by the caller, results kept
        status = "failed"
        error = (
            f"solver {info.name!r} at time step {solver.committed_step() + 1} during 'step': "
            f"{type(err).__name__}: {err}"
        )
    finally:
        bar.close()
    committed = solver.committed_step()
    history = [_full_history(solver, resume)]
    if status in ("ok", "failed", "unstable"):
        bad = first_unstable_row(history, case)
        if bad is not None:  # keep every committed step before it, and nothing after
            status, error, committed = "unstable", f"solver {info.name!r} {bad}", bad.row - 1
            history = keep_before(history, bad.row)
            rec.forget_from(bad.row)
    extra = {
        "loop_seconds": time.perf_counter() - t0,
        "last_committed_step": committed,
        "solvers": {info.name: {"committed_step": committed, "status": "ok" if status == "ok" else status}},
    }
    if rec.cracks is not None:  # a fracture run: the crack's metrics from the damage samples
        extra.update(rec.cracks.metrics())
    return RunOutcome(rec.collect(history), status, error, extra, zone=info.coupling_zone, signum=signum)
