"""What a run records between time steps: snapshots, progress, result arrays.

Every run loop (the monolithic march and the Schwarz iterations) commits steps and tells a
:class:`StepClock` so; the clock grabs the snapshots that are due, moves the progress bar and
says how far the loop may run before it must come back (the next snapshot). The
:class:`Recorder` turns the solvers' per-commit histories and the snapshots into the arrays
of ``result.npz``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from pdfe.cases.base import CaseBase
from pdfe.coupling_manager.layouts import layout_of
from pdfe.protocols.lifecycle import SolverInfo


class FieldSource(Protocol):
    """Anything with committed fields and a per-commit history (a Solver or an endpoint)."""

    def fields(self) -> dict[str, np.ndarray]: ...

    def probe_history(self, first_row: int = 0) -> dict[str, np.ndarray]: ...


def snapshot_steps(case: CaseBase) -> list[int]:
    """Step index nearest each snapshot time (the actual time is stored as ``snapshot_t``)."""
    return [int(round(ts / case.time.dt)) for ts in case.time.snapshot_times]


def empty_history(n_probes: int = 0) -> dict[str, np.ndarray]:
    """A history with no rows (the shape of ``probe_history``)."""
    return {
        "step": np.zeros(0, dtype=np.int64),
        "t": np.zeros(0),
        "probes": np.zeros((0, n_probes)),
        "kinetic": np.zeros(0),
        "strain": np.zeros(0),
    }


class Recorder:
    """Grabs subdomain snapshots at the snapshot steps and assembles ``result.npz`` arrays.

    ``sources`` are all solvers (or endpoints) of the run, ``infos`` their descriptions; which
    probes become which arrays (a bar's tip x = L, a plate's probe points) the case's layout says.
    Energies are summed over them.
    """

    def __init__(self, case: CaseBase, sources: Sequence[FieldSource], infos: Sequence[SolverInfo]):
        self.case = case
        self.layout = layout_of(case)
        self.sources = list(sources)
        self.infos = list(infos)
        self.steps = snapshot_steps(case)
        self._pending = sorted(set(self.steps))
        self.snaps: dict[int, list[dict[str, np.ndarray]]] = {}
        self.actual: dict[int, int] = {}
        #: a fracture run's damage samples (coupling_manager.crack_metrics), None for the elastic cases
        self.cracks = None
        if getattr(case, "fracture", False):
            from pdfe.coupling_manager.crack_metrics import CrackTracker

            self.cracks = CrackTracker(case)
        self._sampled = -1
        if 0 in self._pending:
            self.grab(0)
        elif self.cracks is not None:
            self.sample(0)

    def restore(
        self,
        snaps: dict[int, list[dict[str, np.ndarray]]],
        actual: dict[int, int],
        step: int,
        extra: dict[str, np.ndarray] | None = None,
        infos_at=None,
    ) -> None:
        """Continue a run from ``step``: the snapshots it took (from a checkpoint) and those still due, and
        what :meth:`extra_state` kept (a fracture run's damage samples). ValueError when a snapshot's fields are
        not of the shapes these solvers have (``x``, ``u``, ``v``, ``a`` ``[n, dim]``, ``damage`` ``[n]``), or
        had at its step: ``infos_at(s)``, the descriptions in force then (an adaptive run's band moved since)."""
        for s, per in snaps.items():
            infos = self.infos if infos_at is None else infos_at(s)
            if len(per) != len(infos):
                raise ValueError(f"--resume: the restart file's snapshot of step {s} holds {len(per)} solvers")
            for fields, info in zip(per, infos):
                want = {"x": (info.n_nodes, info.dim), "u": (info.n_nodes, info.dim), "damage": (info.n_nodes,)}
                want.update(v=want["x"], a=want["x"])
                for name, arr in fields.items():
                    if name in want and np.shape(arr) != want[name]:
                        raise ValueError(
                            f"--resume: the restart file's snapshot of step {s} has {info.name} field {name!r} of "
                            f"shape {list(np.shape(arr))}, the solver's is {list(want[name])}"
                        )
                if "u" not in fields:
                    raise ValueError(f"--resume: the restart file's snapshot of step {s} has no {info.name} field 'u'")
        self.snaps, self.actual = dict(snaps), dict(actual)
        self._pending = [s for s in sorted(set(self.steps)) if s > step and s not in self.snaps]
        if self.cracks is not None:
            self.cracks.restore({k[len("crack/") :]: v for k, v in (extra or {}).items() if k.startswith("crack/")})
            self._sampled = step

    def forget_from(self, step: int) -> None:
        """Drop the snapshots of fields from ``step`` on (an unstable run keeps only what came before)."""
        for s in [s for s, actual in self.actual.items() if actual >= step]:
            self.snaps.pop(s, None)
            self.actual.pop(s, None)

    def extra_state(self) -> dict[str, np.ndarray]:
        """What a restart file must keep beyond the snapshots (``crack/...``: a fracture run's samples)."""
        return {f"crack/{k}": v for k, v in self.cracks.state().items()} if self.cracks is not None else {}

    def next_snapshot_step(self) -> int | None:
        """The next step at which the loop must report back (a snapshot, or a fracture run's damage sample)."""
        nxt = self._pending[0] if self._pending else None
        if self.cracks is not None:
            s = self.cracks.next_step(self._sampled)
            if s is not None:
                nxt = s if nxt is None else min(nxt, s)
        return nxt

    def grab(self, step: int, fields_step: int | None = None) -> None:
        """Store every solver's committed fields for snapshot ``step`` (``fields_step`` is the step they
        actually belong to when it differs: a subcycled coupling's window end); a fracture run's damage
        sample is taken from them when due. Steps that are only a sample's take that alone."""
        if not (self._pending and self._pending[0] == step):
            self.sample(step, fields_step)
            return
        fields = [s.fields() for s in self.sources]
        self.snaps[step] = fields
        self.actual[step] = step if fields_step is None else fields_step
        self._pending.pop(0)
        if self.cracks is not None and self.cracks.due(step) or step == 0:
            self._take_sample(step, fields)

    def sample(self, step: int, fields_step: int | None = None) -> None:
        """A fracture run's damage sample of ``step`` (nothing for the elastic cases)."""
        if self.cracks is not None and step > self._sampled:
            self._take_sample(step, [s.fields() for s in self.sources])

    def _take_sample(self, step: int, fields: list[dict[str, np.ndarray]]) -> None:
        if self.cracks is not None:
            self._sampled = step
            self.cracks.sample(step, fields)

    def _on_nodes(self, f: dict[str, np.ndarray], info: SolverInfo, nodes: np.ndarray) -> _Taken:
        return _Taken(f, info, nodes, 1e-3 * min(self.case.fe_dx, self.case.pd_dx))

    def collect(self, histories: list[dict[str, np.ndarray]] | None = None) -> dict[str, np.ndarray]:
        """Result arrays: t, tip_u, snapshot_t, x_<model>, snap_<model>, energy (+ parts)."""
        case = self.case
        hist = histories if histories is not None else [s.probe_history(0) for s in self.sources]
        n_rows = min(len(h["t"]) for h in hist)
        every = case.time.output_every
        rows = np.arange(0, n_rows, every)
        if n_rows and rows[-1] != n_rows - 1:
            rows = np.append(rows, n_rows - 1)
        out: dict[str, np.ndarray] = {"t": hist[0]["t"][rows]}
        out.update(self.layout.probe_arrays(case, self.infos, hist, rows))  # tip_u (a bar's x = L), plates' probes
        kin = sum(h["kinetic"][rows] for h in hist)
        strain = sum(h["strain"][rows] for h in hist)
        out["energy_kinetic"], out["energy_strain"], out["energy"] = kin, strain, kin + strain
        done = [s for s in self.steps if s in self.snaps]
        out["snapshot_t"] = np.array([self.actual.get(s, s) * case.time.dt for s in done])
        for k, info in enumerate(self.infos):
            for sub in info.subdomains.values():
                nodes = sub.node_array()
                out[f"x_{sub.model}"] = self.layout.node_values(info.x[nodes])
                takes = [self._on_nodes(self.snaps[s][k], info, nodes) for s in done]
                snaps = np.array([t("u") for t in takes]) if done else np.zeros((0, nodes.size, info.dim))
                out[f"snap_{sub.model}"] = self.layout.node_values(snaps)
                if done and all("damage" in self.snaps[s][k] for s in done):
                    out[f"damage_{sub.model}"] = np.array([t("damage") for t in takes])
                if any(t.moved for t in takes):  # an adaptive run: 1 where the node was this model's then
                    out[f"{sub.model}_region"] = np.array([t.owned for t in takes], dtype=float)
        if self.cracks is not None:
            out.update(self.cracks.arrays())
        return out


class _Taken:
    """A snapshot's fields on the final description's nodes: the same nodes, or (after an adaptive run's move)
    matched by position, NaN where the node was not this solver's then (``owned`` False, ``moved`` True)."""

    def __init__(self, f: dict[str, np.ndarray], info: SolverInfo, nodes: np.ndarray, tol: float):
        self.f, self.nodes = f, nodes
        x = np.asarray(f["x"])
        self.moved = not (x.shape == info.x.shape and np.array_equal(x, info.x))
        if self.moved:
            from pdfe.coupling_manager.adaptive import match_rows

            self.idx = match_rows(info.x[nodes], x, tol)
            self.owned = self.idx >= 0
        else:
            self.owned = np.ones(nodes.size, dtype=bool)

    def __call__(self, key: str) -> np.ndarray:
        a = np.asarray(self.f[key])
        if not self.moved:
            return a[self.nodes]
        got = np.full((self.nodes.size, *a.shape[1:]), np.nan)
        got[self.owned] = a[self.idx[self.owned]]
        return got


class Progress:
    """A tqdm bar on standard error that appears only on runs longer than ~2 s, only when standard
    error is a terminal (a log file gets no carriage returns), and never with ``quiet``."""

    def __init__(self, total: int, desc: str, quiet: bool):
        self._bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit="step", delay=2.0, mininterval=0.5, leave=False)

    def update(self, n: int) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class RunInterrupted(Exception):
    """The run was asked to stop (SIGINT or SIGTERM): raised at the next step boundary."""

    def __init__(self, signum: int, step: int):
        import signal

        super().__init__(f"interrupted by {signal.Signals(signum).name} after time step {step}")
        self.signum, self.step = signum, step


class RunControl:
    """What may stop a run or make it write a restart file, between time steps.

    ``checkpoint_every``: steps between checkpoints (None: every ``checkpoint_seconds`` of wall
    time); the loop owner sets ``writer(step)``, which writes one. ``request_stop(signum)`` (a
    signal handler) makes the next boundary write a checkpoint and raise :class:`RunInterrupted`.
    """

    def __init__(self, checkpoint_every: int | None = None, checkpoint_seconds: float = 60.0):
        import time

        self.checkpoint_every = checkpoint_every
        self.checkpoint_seconds = checkpoint_seconds
        self.writer = None
        self.stop_signal: int | None = None
        self.checkpoints = 0
        self._clock = time.monotonic
        self._last = time.monotonic()

    def request_stop(self, signum: int) -> None:
        self.stop_signal = signum

    def next_step(self, after: int) -> int | None:
        """The next step-based checkpoint after ``after``, or None."""
        k = self.checkpoint_every
        return None if not k else (after // k + 1) * k

    def due(self, step: int) -> bool:
        """True when the loop must settle at ``step`` (both solvers committed, no trial) for this control."""
        if self.writer is None and self.stop_signal is None:
            return False
        if self.stop_signal is not None:
            return True
        if self.checkpoint_every:
            return step % self.checkpoint_every == 0
        return self._clock() - self._last > self.checkpoint_seconds

    def settled(self, step: int, last: bool = False) -> None:
        """Both solvers committed ``step`` with no trial pending: checkpoint if due, stop if asked."""
        if self.writer is not None and not last and (self.stop_signal is not None or self.due(step)):
            self.writer(step)
            self.checkpoints += 1
            self._last = self._clock()
        if self.stop_signal is not None and not last:
            raise RunInterrupted(self.stop_signal, step)


class StepClock:
    """The bookkeeping every run loop does after it commits steps: snapshots that are due,
    progress, checkpoints and stop requests (:class:`RunControl`), and the furthest step the loop
    may reach before it must report back."""

    def __init__(
        self,
        recorder: Recorder,
        n_steps: int,
        progress: Progress | None = None,
        control: RunControl | None = None,
        first: int = 0,
        guard=None,
    ):
        self.recorder = recorder
        #: ``guard(step)`` raises (``stability.RunUnstable``) when the committed ``step`` is unstable
        self.guard = guard
        self.n_steps = n_steps
        self.progress = progress
        self.control = control
        self.committed = first
        if progress is not None and first:
            progress.update(first)

    def limit(self, first: int, want: int) -> int:
        """How many steps from ``first`` on (at most ``want``) a loop may run before reporting."""
        m = min(want, self.n_steps - first + 1)
        for nxt in (self.recorder.next_snapshot_step(), self.control.next_step(first - 1) if self.control else None):
            if nxt is not None and nxt >= first:
                m = min(m, nxt - first + 1)
        return max(m, 1)

    def due(self, step: int) -> bool:
        """True when ``step`` must be settled (committed by both) before the loop goes on."""
        return self.recorder.next_snapshot_step() == step or (self.control is not None and self.control.due(step))

    def advanced(self, step: int, fields_step: int | None = None, settled: bool = True) -> None:
        """Steps up to ``step`` are committed by every solver (the fields belong to ``fields_step``
        when it differs, e.g. a subcycled window's end): grab snapshots due, move the bar, and, when
        ``settled`` (no trial pending anywhere), write a checkpoint if due and stop if asked."""
        rec = self.recorder
        if self.guard is not None:  # before any snapshot or checkpoint of an unstable state
            self.guard(step)
        nxt = rec.next_snapshot_step()
        while nxt is not None and nxt <= step:
            rec.grab(nxt, fields_step=fields_step)
            nxt = rec.next_snapshot_step()
        if self.progress is not None and step > self.committed:
            self.progress.update(step - self.committed)
        self.committed = max(self.committed, step)
        if settled and self.control is not None:
            self.control.settled(step, last=step >= self.n_steps)


class LogCapture:
    """Collect what the ``pdfe`` logger says while a run lasts (the result's ``run.log``)."""

    def __init__(self, logger: str = "pdfe"):
        import io
        import logging

        self._log = logging.getLogger(logger)
        self._buf = io.StringIO()
        self._handler = logging.StreamHandler(self._buf)
        self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        self._level = self._log.level

    def __enter__(self) -> LogCapture:
        import logging

        self._log.addHandler(self._handler)
        if self._log.level == logging.NOTSET or self._log.level > logging.INFO:
            self._log.setLevel(logging.INFO)
        return self

    def __exit__(self, *exc) -> None:
        self._log.removeHandler(self._handler)
        self._log.setLevel(self._level)

    @property
    def text(self) -> str:
        """Everything logged so far."""
        return self._buf.getvalue()
