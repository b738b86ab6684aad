"""Shared fixtures: an isolated reference cache per test session, a small case of each dimension."""

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """One cache of references and critical steps ($PDFE_CACHE) for the whole session and nothing else: set
    before any fixture of any scope runs (a module fixture's runs, the solver processes and study workers
    they launch included), so each reference is computed once per session and never read from ~/.cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PDFE_CACHE", str(tmp_path_factory.getbasetemp() / "pdfe-cache"))
        yield


#: a small case of each dimension (a run takes about a second): the case and its overrides. Bar: SPEC case 1
#: on 1 mm grids, the interface at 0.9 m (the released end's wave crosses it after 0.28 ms), 2667 steps;
#: plate: 0.04 x 0.02 m periodic in y, x_I = 0.02 m, a short pulse that crosses it, 120 steps
SMALL_CASES = {
    1: (
        "free_vibration",
        [
            "fe.dx=1e-3",
            "pd.dx=1e-3",
            "coupling.x_interface=0.9",
            "time.t_end=4e-4",
            "time.snapshot_times=[3e-4, 4e-4]",
            "metrics.tip_windows=[]",
        ],
    ),
    2: (
        "plate_wave",
        [
            "geometry.Lx=0.04",
            "geometry.Ly=0.02",
            "coupling.x_interface=0.02",
            "coupling.zone_length=0.006",
            "loading.drive.tau=5e-6",
            "loading.drive.t0=2e-5",
            "time.t_end=1.2e-4",
            "time.snapshot_times=[6e-5, 1.1e-4]",
            "metrics.reflection_time=1.1e-4",
        ],
    ),
}


@pytest.fixture
def small_case():
    """``small_case(dim, *overrides)``: the small case of that dimension (:data:`SMALL_CASES`) with more overrides."""
    from pdfe.cases import load_case

    def make(dim: int, *extra: str):
        name, overrides = SMALL_CASES[dim]
        return load_case(name, overrides + list(extra))

    return make


#: the fault kind (a solver that fails on purpose at a given step): tests/faults/pdfe_faults.py
FAULTS = Path(__file__).resolve().parent / "faults"


@pytest.fixture
def faulty(monkeypatch):
    """``faulty("<kind>:<action>@<step>")``: the fault kind ``faulty`` registered for this process and the solver
    processes it launches, failing as the spec says (tests/faults/pdfe_faults.py); give ``pd="faulty"`` or
    ``fe="faulty"`` (or the method ``faulty``) to the run."""
    from pdfe.solvers.registry import solver_kinds

    monkeypatch.syspath_prepend(str(FAULTS))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(FAULTS), os.environ.get("PYTHONPATH", "")]))
    solver_kinds.cache_clear()
    yield lambda spec: monkeypatch.setenv("PDFE_FAULT", spec)
    solver_kinds.cache_clear()
