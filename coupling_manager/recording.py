"""Collect what a run outputs (tip history, snapshots, energies) from one or more solvers."""

from __future__ import annotations

import numpy as np

from cases.schema import Case
from protocols.solver_api import Solver


def snapshot_steps(case: Case) -> list[int]:
    """Step index nearest each snapshot time (the actual time is stored as ``snapshot_t``)."""
    return [int(round(ts / case.time.dt)) for ts in case.time.snapshot_times]


class Recorder:
    """Grabs subdomain snapshots at the snapshot steps and assembles ``result.npz`` arrays.

    ``solvers`` are all solvers of the run; the bar end x = L is the probe of the solver
    whose nodes reach L. Energies are summed over the solvers.
    """

    def __init__(self, case: Case, solvers: list[Solver]):
        self.case = case
        self.solvers = solvers
        self.infos = [s.describe() for s in solvers]
        self.steps = snapshot_steps(case)
        self._pending = sorted(set(self.steps))
        self.snaps: dict[int, list[dict[str, np.ndarray]]] = {}
        self.actual: dict[int, int] = {}
        if 0 in self._pending:
            self.grab(0)

    def next_snapshot_step(self) -> int | None:
        """The next step at which :meth:`grab` must be called, or None."""
        return self._pending[0] if self._pending else None

    def grab(self, step: int, fields_step: int | None = None) -> None:
        """Store every solver's committed fields for snapshot ``step``; ``fields_step`` is the step
        they actually belong to when it differs (subcycled coupling: the window end)."""
        self.snaps[step] = [s.fields() for s in self.solvers]
        self.actual[step] = step if fields_step is None else fields_step
        if self._pending and self._pending[0] == step:
            self._pending.pop(0)

    def collect(self, histories: list[dict[str, np.ndarray]] | None = None) -> dict[str, np.ndarray]:
        """Result arrays: t, tip_u, snapshot_t, x_<model>, snap_<model>, energy (+ parts)."""
        case = self.case
        hist = histories if histories is not None else [s.probe_history(0) for s in self.solvers]
        n_rows = min(len(h["t"]) for h in hist)
        every = case.time.output_every
        rows = np.arange(0, n_rows, every)
        if n_rows and rows[-1] != n_rows - 1:
            rows = np.append(rows, n_rows - 1)
        out: dict[str, np.ndarray] = {"t": hist[0]["t"][rows]}
        L = case.geometry.L
        tip = None
        for info, h in zip(self.infos, hist):
            if h["probes"].shape[1] and np.isclose(max(info.x), L):
                tip = h["probes"][rows, 0]
        out["tip_u"] = tip if tip is not None else np.full(rows.size, np.nan)
        kin = sum(h["kinetic"][rows] for h in hist)
        strain = sum(h["strain"][rows] for h in hist)
        out["energy_kinetic"], out["energy_strain"], out["energy"] = kin, strain, kin + strain
        done = [s for s in self.steps if s in self.snaps]
        out["snapshot_t"] = np.array([self.actual.get(s, s) * case.time.dt for s in done])
        for k, (info, solver) in enumerate(zip(self.infos, self.solvers)):
            for sub in info.subdomains.values():
                nodes = np.asarray(sub.nodes)
                out[f"x_{sub.model}"] = np.asarray(info.x)[nodes]
                out[f"snap_{sub.model}"] = (
                    np.array([self.snaps[s][k]["u"][nodes] for s in done]) if done else np.zeros((0, nodes.size))
                )
        return out
