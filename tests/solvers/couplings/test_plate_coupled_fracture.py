"""What the two breaking monolithic plate couplings share (docs/fracture.md section 10), for each of Arlequin and
Splice on the reduced crack plate: SPEC "Fracture"'s targets against full PD on the same grid, the
damage_at_interface stop, full PD's force beyond the coupling region. The method-specific checks (refusals, the
energy balance and the intact coupling bonds) are in test_plate_arlequin.py and test_plate_splice.py."""

import numpy as np
import pytest
from plate_coupling_cases import crack_against_full_pd, far_forces_and_full_pd, stop_at_the_zone

from pdfe.cli import EXIT_RUN_FAILED


@pytest.mark.parametrize(
    "method,zone",
    [("arlequin", [-0.011333333, -0.009333333]), ("splice", [-0.011, -0.009])],  # the band; (x_I - delta, x_I + delta)
)
def test_breaking_coupling_against_full_pd_on_the_reduced_crack_plate(method, zone):
    """SPEC "Fracture" targets on the reduced plate (x_I = -10 mm; Arlequin's band [-11.33, -9.33] mm, kappa 2e7 N/m;
    the symmetric splice): the tip within one delta of full PD's at every 0.5 us sample (measured: Arlequin 0.33 mm,
    Splice equal at every sample), initiation at the same sample, branching within 1 us (Arlequin one sample, 0.47
    us, earlier; Splice the same sample), the bonds broken by the load within 3 % (2,393 and 2,401 against 2,419),
    no cracked node farther than delta from full PD's."""
    m, ev, ref, case = crack_against_full_pd(method)
    assert m["status"] == "ok" and m["coupling_zone"] == pytest.approx(zone, abs=1e-8)
    assert m["crack_branching_time"] == ev["branching"] and m["broken_bonds"] == ev["broken"]
    assert m["crack_tip_difference_max"] <= case.delta
    assert ev["initiation"] == ref["initiation"]
    assert abs(ev["branching"] - ref["branching"]) <= 1e-6
    assert abs(ev["broken"] / ref["broken"] - 1) < 0.03
    assert m["cracked_nodes_apart_share"] == 0.0


@pytest.mark.parametrize("method", ["arlequin", "splice"])
def test_breaking_coupling_stops_when_damage_reaches_the_coupling_zone(method, tmp_path, capsys):
    """x_I = -1 mm: the crack's first damage lies within schwarz.damage_margin of the coupling zone (Arlequin's band,
    which ends at the notch tip; Splice's (x_I - delta, x_I + delta)): exit 3, status damage_at_interface naming
    time, position and distance, every committed step kept."""
    code, metrics, res, case = stop_at_the_zone(method, tmp_path, capsys)
    assert code == EXIT_RUN_FAILED and metrics["status"] == "damage_at_interface"
    msg = metrics["error"]
    assert "damage at t = " in msg and " s at (" in msg and "m from the coupling zone" in msg and "damage_margin" in msg
    last = metrics["last_committed_step"]
    assert 0 < last < case.n_steps and res["t"][-1] == pytest.approx(last * case.time.dt)
    assert res["crack_tip_t"][-1] == pytest.approx(last * case.time.dt)


@pytest.mark.parametrize("method", ["arlequin", "splice"])
def test_breaking_coupling_far_rows_are_full_pd_rows_bitwise(method):
    """Beyond the coupling region a PD node's bonds are full PD's, in the same order: its force is full PD's bitwise."""
    f, fr = far_forces_and_full_pd(method, beyond=-0.009 + 3.5e-3)
    assert f.shape[0] > 2000 and np.array_equal(f, fr)
