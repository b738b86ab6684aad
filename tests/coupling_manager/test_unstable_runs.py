"""An unstable run (issue 27): a committed non-finite value, or an energy past the stated bound over the
input work (coupling_manager.stability), stops the run with status ``unstable`` (exit 3), every committed
step before it kept, nothing after. Faults come from the fault kind at a given step (events, no sleeps)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pdfe.cases import load_case
from pdfe.cli import main
from pdfe.coupling_manager import stability
from pdfe.coupling_manager.api import RunFailed, run
from pdfe.coupling_manager.results import read_result

CASE = ["time.t_end=3e-4", "time.snapshot_times=[1e-4, 2.5e-4]", "metrics.tip_windows=[]"]  # 2,000 steps


def _unstable(out: Path, before: int) -> dict:
    r = read_result(out)
    m = r.metrics
    assert m["status"] == "unstable", m
    assert "unstable at time step" in m["error"]
    assert m["last_committed_step"] < before
    assert r["t"].size == m["last_committed_step"] + 1  # every step before it, and only those
    for name in ("t", "energy", "energy_kinetic", "energy_strain", "tip_u"):
        assert np.all(np.isfinite(r[name])), name
    # the snapshot of step 667 (1e-4 s) came before it, the one of step 1667 is dropped
    assert r["snapshot_t"].size == 1
    return m


@pytest.mark.parametrize("action,at", [("nan", 1000), ("grow", 1000)])
def test_monolithic_run_stops_unstable(tmp_path, faulty, action, at):
    faulty(f"fe:{action}@{at}")
    case = load_case("free_vibration", CASE)
    with pytest.raises(RunFailed) as err:
        run(case, "faulty", out=tmp_path / "r")
    assert err.value.result.status == "unstable"
    m = _unstable(tmp_path / "r", at + (0 if action == "nan" else 20))
    if action == "nan":
        assert m["last_committed_step"] == at - 1 and "non-finite" in m["error"]
    else:
        assert "exceeds the bound" in m["error"] and f"{stability.GROWTH:.0e}" in m["error"]


def test_unstable_run_exits_3(tmp_path, faulty):
    faulty("fe:nan@1000")
    argv = ["run", "free_vibration", "--method", "faulty", "--out", str(tmp_path / "r"), "--quiet"]
    assert main(argv + [f"--set={s}" for s in CASE]) == 3
    _unstable(tmp_path / "r", 1000)


@pytest.mark.parametrize("mode", ["peer", "relay"])
@pytest.mark.parametrize("action", ["nan", "grow"])
def test_coupled_run_stops_unstable(tmp_path, faulty, mode, action):
    """The PD solver process commits a NaN (or blows up): in both Schwarz modes the run ends unstable."""
    faulty(f"pd:{action}@1000")
    case = load_case("free_vibration", CASE)
    with pytest.raises(RunFailed):
        run(case, "schwarz", pd="faulty", out=tmp_path / "r", transport={"mode": mode})
    m = _unstable(tmp_path / "r", 1000 + (0 if action == "nan" else 20))
    if action == "nan":
        assert m["last_committed_step"] == 999


def test_first_unstable_row_and_the_bound():
    case = load_case("free_vibration", CASE)
    w = stability.input_work(case)
    e0 = 0.5 * case.material.E * case.geometry.A * case.loading.u0**2 / case.geometry.L
    assert w == pytest.approx(e0)  # a released pre-strain: its strain energy is all the input
    assert stability.energy_bound(case, e0) == pytest.approx(stability.GROWTH * e0)

    def hist(kin):
        n = len(kin)
        return {
            "step": np.arange(n),
            "t": np.arange(n) * 1e-6,
            "probes": np.zeros((n, 1)),
            "kinetic": np.array(kin, dtype=float),
            "strain": np.zeros(n),
        }

    assert stability.first_unstable_row([hist([e0, e0, e0])], case) is None
    bad = stability.first_unstable_row([hist([e0, e0, 2 * stability.GROWTH * e0, np.nan])], case)
    assert bad.row == 2 and "exceeds the bound" in str(bad)
    bad = stability.first_unstable_row([hist([e0, e0]), hist([0.0, np.inf])], case)
    assert bad.row == 1 and "non-finite" in str(bad)
    kept = stability.keep_before([hist([e0, e0, np.nan])], 2)
    assert kept[0]["t"].size == 2


def test_cases_without_a_scale_only_stop_on_non_finite_values():
    case = load_case("free_vibration", CASE + ["loading.u0=0.0"])
    assert stability.input_work(case) == 0.0 and stability.energy_bound(case, 0.0) is None


@pytest.mark.parametrize("name", ["free_vibration", "plate_wave"])
def test_builtin_cases_have_a_finite_positive_bound(name):
    case = load_case(name)
    assert 0 < stability.input_work(case) < np.inf


def test_plate_dirichlet_junction_stops_unstable(tmp_path, small_case):
    """The issue's example: the plain Dirichlet junction at FE 2 mm on a small plate grows slowly without
    bound (it once finished 'ok' with its energy grown 3.6e17-fold); it now stops at the bound."""
    case = small_case(2, "schwarz.junction='dirichlet'", "fe.dx=2e-3", "time.t_end=8e-3", "time.snapshot_times=[6e-5]")
    with pytest.raises(RunFailed):
        run(case, "schwarz", out=tmp_path / "r")
    r = read_result(tmp_path / "r")
    m = r.metrics
    assert m["status"] == "unstable" and "exceeds the bound" in m["error"], m
    assert 0 < m["last_committed_step"] < case.n_steps and r["t"].size == m["last_committed_step"] + 1
    bound = stability.energy_bound(case, 0.0)
    assert np.all(r["energy"] <= bound) and r["energy"][-1] > 0.5 * bound
