"""Fracture cases through the runner: the crack metrics, damage outputs, restarts and refusals.

The reduced plate (40 x 16 mm, the notch to the plate's centre, twice SPEC's traction, 12 us) breaks,
runs and branches within seconds; the full SPEC plate at m = 3 runs in CI too (about 10 s of PD).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from crack_plates import REDUCED_CRACK

from pdfe.cases import CaseError, load_case
from pdfe.coupling_manager.api import RunFailed, run
from pdfe.coupling_manager.crack_metrics import rayleigh_speed

SMALL = REDUCED_CRACK


@pytest.fixture(scope="module")
def small_pd(tmp_path_factory):
    """The reduced plate's full-PD run (result directory and Result)."""
    out = tmp_path_factory.mktemp("crack") / "pd"
    return out, run(load_case("crack_branching", SMALL), "pd", out=out)


def test_the_crack_runs_breaks_bonds_and_its_metrics_are_reported(small_pd):
    out, r = small_pd
    m, a = r.metrics, r.arrays
    assert m["status"] == "ok" and m["broken_bonds"] > 100
    assert 0 < m["crack_initiation_time"] < 6e-6  # the first sample with a bond broken by the load
    assert 0.2 < m["crack_tip_speed_over_cR"] < 0.7 and m["rayleigh_speed"] == pytest.approx(3099, abs=2)
    assert 0.005 < m["crack_tip_x_final"] < 0.02  # measured from the notch tip (0, 0)
    assert m["fracture_energy"] > m["fracture_energy_nominal"] > 0  # stored at breaking overshoots w(s0)
    # every broken bond's nominal energy is G0 h per unit length of crack on the lattice, to its own ratio
    assert 0.9 < m["fracture_energy_nominal_over_G0_length"] < 2.0
    t, tip = a["crack_tip_t"], a["crack_tip_x"]
    assert t.size == m["crack_samples"] and np.all(np.diff(t) > 0) and tip[0] == pytest.approx(0.0, abs=1e-3)
    assert np.nanmax(tip) == pytest.approx(m["crack_tip_x_final"])
    phi = a["damage_pd"]
    assert phi.shape == (2, a["x_pd"].shape[0]) and np.all((phi >= 0) & (phi <= 1))
    assert np.all(phi[1] >= phi[0] - 1e-15)  # breaking is irreversible
    vtu = (out / "snapshot_pd_001.vtu").read_bytes()
    assert b'Name="damage"' in vtu


def test_the_crack_is_symmetric_about_the_notch_line(small_pd):
    """The plate, the notch and the load are symmetric about y = 0 on the cell-centred grid: so is the damage."""
    _, r = small_pd
    x, phi = r.arrays["x_pd"], r.arrays["damage_pd"][-1]
    key = {(round(px * 1e6), round(py * 1e6)): k for k, (px, py) in enumerate(x)}
    mirror = np.array([key[(round(px * 1e6), round(-py * 1e6))] for px, py in x])
    np.testing.assert_allclose(phi, phi[mirror], atol=1e-12)


def test_a_resumed_fracture_run_equals_the_uninterrupted_one_bit_for_bit(tmp_path, faulty, small_pd):
    """Broken bonds and the crack samples are restart state: a run failing at step 130, resumed from its
    restart file of step 100, ends with the uninterrupted run's arrays and crack metrics."""
    case = load_case("crack_branching", SMALL)
    faulty("pd:error@130")
    with pytest.raises(RunFailed, match="continue with: pdfe run --resume"):
        run(case, "faulty", out=tmp_path / "r", checkpoint_every=50)
    faulty("pd:error@100000")
    resumed = run(case, "faulty", out=tmp_path / "r", overwrite=True, resume=tmp_path / "r")
    assert resumed.metrics["resumed_from_step"] == 100
    whole = small_pd[1]
    for k in whole.keys():
        np.testing.assert_array_equal(resumed[k], whole[k], err_msg=k)
    for k in ("broken_bonds", "crack_initiation_time", "crack_branching_time", "fracture_energy", "crack_tip_speed"):
        a, b = resumed.metrics[k], whole.metrics[k]
        assert a == b or (math.isnan(a) and math.isnan(b)), k


def test_what_a_fracture_case_refuses_names_the_field():
    with pytest.raises(ValueError, match="the FE plate alone cannot model its cracks; run method 'pd'"):
        run(load_case("crack_branching", SMALL), "fe")
    with pytest.raises(CaseError, match="cracks, pd.no_fail_edges.*belong to the fracture cases: give material.G0"):
        load_case("plate_wave", ["cracks=[{x0=0.0,y0=0.05,x1=0.05,y1=0.05}]", "pd.no_fail_edges=['top']"])
    with pytest.raises(CaseError, match=r"cracks\[0\] end \(0.2, 0.0\) \(x1, y1\) lies outside the plate"):
        load_case("crack_branching", ["cracks=[{x0=-0.05,y0=0.0,x1=0.2,y1=0.0}]"])
    with pytest.raises(CaseError, match="zero length"):
        load_case("crack_branching", ["cracks=[{x0=0.0,y0=0.0,x1=0.0,y1=0.0}]"])


def test_spec_crack_branching_plate_at_m3_branches_as_the_benchmark_does():
    """SPEC "Fracture" at m = 3 in full PD (300 x 120 nodes, 642 steps). The ranges are the spread between
    the m = 3 and m = 4 grids of docs/fracture.md (the discretisation floor), not a fit to one run."""
    m = run("crack_branching", "pd").metrics
    assert m["status"] == "ok"
    assert 5e-6 < m["crack_initiation_time"] < 8e-6
    assert 0.33 < m["crack_tip_speed_over_cR"] < 0.47
    assert 19e-6 < m["crack_branching_time"] < 24e-6 and 0.012 < m["crack_branching_x"] < 0.019
    assert 18 < m["crack_branch_half_angle"] < 28
    assert 0.040 < m["crack_tip_x_final"] < 0.050


@pytest.mark.slow
def test_the_mode_i_case_runs_straight_without_branching():
    m = run("crack_mode_I", "pd").metrics
    assert math.isnan(m["crack_branching_time"]) and m["crack_tip_x_final"] > 0.02
    assert m["crack_tip_speed"] < 0.5 * rayleigh_speed(72e9, 2440.0)
