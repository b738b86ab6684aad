"""The adaptive PD zone (coupling_manager/adaptive.py, docs/adaptive.md): the indicator and the rule, and a reduced
crack-branching plate whose PD band starts around the notch tip and grows ahead of the crack, against full PD on
the same grid (SPEC "Fracture" targets: the tip within one delta, branching within 1 us)."""

import math

import numpy as np
import pytest
from crack_plates import CRACK_PLATE, LOAD_4MPA

import pdfe
from pdfe.cases import load_case
from pdfe.coupling_manager.adaptive import AdaptRule, damage_front, grown_damage, run_adaptive
from pdfe.coupling_manager.plate_metrics import fracture_comparison

#: SPEC's plate reduced to 40 x 16 mm at 4 MPa (as test_coupled_fracture.py); the band starts as [-6, 3] mm around
#: the notch tip (x = 0): 3 delta ahead of it, 6 behind (at x_I = -1 mm the 4 MPa load's damage behind the tip stops it)
REDUCED = [
    *CRACK_PLATE,
    LOAD_4MPA,
    "coupling.x_interface=-0.006",
    "coupling.x_interface_right=0.003",
    "schwarz.adaptive=true",
]


def reduced(*extra):
    return load_case("crack_branching", REDUCED + list(extra))


def test_the_rule_moves_ahead_of_the_front_and_only_then():
    c = reduced()
    rule = AdaptRule.of(c)
    d = c.delta
    assert rule.threshold == pytest.approx(6 * d) and rule.margin == pytest.approx(16 * d)
    assert rule.every == round(2.5e-7 / c.time.dt)
    assert rule.decide(-math.inf, 0.003) is None  # no damage grew
    assert rule.decide(0.003 - 6 * d - 1e-6, 0.003) is None  # farther than the threshold
    # the front + the margin, rounded up to whole FE elements from the starting interface
    assert rule.step == c.fe.dx and rule.base == 0.003
    assert rule.decide(0.0, 0.003) == pytest.approx(0.003 + math.ceil((16 * d - 0.003) / c.fe.dx) * c.fe.dx)
    assert rule.decide(0.0, 0.003) - 16 * d < c.fe.dx and rule.decide(-c.fe.dx, 0.003) == pytest.approx(
        rule.decide(0.0, 0.003) - c.fe.dx
    )
    assert rule.decide(rule.x_max - 3 * d, rule.x_max - d) == math.inf  # past the last band: to the edge
    assert rule.decide(0.019, math.inf) is None  # PD reaches the edge: nothing left to move
    with pytest.raises(ValueError, match="adapt_margin"):
        AdaptRule.of(reduced("schwarz.adapt_margin=0.002", "schwarz.adapt_threshold=0.003"))


def test_grown_damage_is_measured_against_the_start_node_by_node():
    x0 = np.array([[0.0, 0.0], [1e-3, 0.0], [2e-3, 0.0]])
    phi0 = np.array([0.5, 0.0, 0.0])
    x = np.vstack([x0, [[3e-3, 0.0]]])  # a node that came with a move
    g = grown_damage(x, np.array([0.5, 0.0, 0.1, 0.2]), x0, phi0, 1e-7)
    assert g.tolist() == [False, False, True, True] and damage_front(x, g) == pytest.approx(3e-3)
    assert damage_front(x, np.zeros(4, dtype=bool)) == -math.inf


#: the reduced plate is too short for the default rule (margin 16 delta: one move, to the edge); a margin of 8 delta
#: with a threshold of 4 delta moves it 3 times
SEVERAL = ["schwarz.adapt_margin=0.008", "schwarz.adapt_threshold=0.004"]


@pytest.fixture(scope="module")
def runs():
    c = reduced(*SEVERAL)
    return c, run_adaptive(c), pdfe.run(c, "pd")


def test_adaptive_band_against_full_pd(runs):
    """Four moves (the last to the right edge); each changes K + U by less than 1e-3 of it (measured 8e-5 to
    9.7e-4: the transferred field on the new discretisation, under breaking). Against full PD on the same grid:
    the tip within 0.33 mm (delta = 1 mm) at every sample, initiation at the same sample, branching 0.47 us later
    (target 1 us), no cracked node farther than delta from the other run's crack, the PD share 0.59 to 0.88."""
    c, r, ref = runs
    m, mr = r.metrics(), ref.metrics
    assert r.status == "ok", r.error
    moves = r.adaptations
    assert len(moves) >= 3 and moves[-1]["x_right_to"] == math.inf
    assert all(a["x_right_to"] > a["x_right_from"] and a["elements"] > 0 and a["pd_nodes_added"] > 0 for a in moves)
    assert all(abs(a["energy_change_rel"]) < 1e-3 for a in moves)
    cmp = fracture_comparison(c, r.arrays(), lambda case, method: ref.arrays)
    assert cmp["crack_tip_difference_max"] <= c.delta
    assert m["crack_initiation_time"] == pytest.approx(mr["crack_initiation_time"])
    assert abs(m["crack_branching_time"] - mr["crack_branching_time"]) <= 1e-6
    assert cmp["cracked_nodes_apart_share"] <= 0.05
    ratio = m["fracture_energy_nominal_over_G0_length"] / mr["fracture_energy_nominal_over_G0_length"]
    assert abs(ratio - 1) < 0.05
    share = np.array(r.share)
    assert np.all(np.diff(share) >= 0) and share[0] < 0.6 and m["pd_share_final"] == share[-1] > 0.85


def test_damage_at_the_fixed_left_interface_stops_the_adaptive_run():
    """The left interface does not move: at x_I = -1 mm the damage behind the notch tip comes within
    schwarz.damage_margin of it and stops the run, named."""
    r = run_adaptive(reduced("coupling.x_interface=-0.001"), steps=60)
    assert r.status == "damage_at_interface" and "left interface" in r.error and "damage_margin" in r.error


def test_pdfe_run_refuses_an_adaptive_case_it_cannot_adapt(tmp_path, capsys):
    """pdfe run adapts (tests/coupling_manager/test_adaptive_run.py); a rule that would move at once again (margin
    not above the threshold) is refused before anything runs (exit 2, naming the fields); a band on an elastic
    plate too."""
    from pdfe.cli import EXIT_BAD_INPUT, main

    sets = [a for s in REDUCED + ["schwarz.adapt_margin=0.002", "schwarz.adapt_threshold=0.003"] for a in ("--set", s)]
    assert main(["run", "crack_branching", *sets, "--transport", "inproc", "--out", str(tmp_path / "a")]) == (
        EXIT_BAD_INPUT
    )
    assert "schwarz.adapt_margin" in capsys.readouterr().err
    band = ["--set", "coupling.x_interface_right=0.9", "--out", str(tmp_path / "b")]
    assert main(["run", "plate_wave", *band]) == EXIT_BAD_INPUT
    assert "x_interface_right" in capsys.readouterr().err


def test_a_fixed_band_runs_in_pdfe_run_and_its_right_zone_is_guarded():
    """A case with coupling.x_interface_right runs as a fixed band through pdfe run (in process and over ZeroMQ:
    bitwise alike, tested in 4 us), and damage coming within schwarz.damage_margin of its right interface stops it
    (damage_at_interface, naming the right interface), as at the left zone."""
    fixed = [s for s in REDUCED if "adaptive" not in s] + ["time.t_end=4e-6", "time.snapshot_times=[2e-6,4e-6]"]
    case = load_case("crack_branching", fixed + ["coupling.x_interface_right=0.012"])
    a = pdfe.run(case, "schwarz", transport={"solvers": "inproc"})
    b = pdfe.run(case, "schwarz")
    assert a.metrics["status"] == b.metrics["status"] == "ok" and a.metrics["broken_bonds"] > 0
    assert b.metrics["transport"] == "zmq" and set(a.arrays) == set(b.arrays)
    assert all(np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True) for k in a.arrays)
    from pdfe.coupling_manager.api import RunFailed

    near = load_case("crack_branching", fixed + ["coupling.x_interface_right=0.003"])
    with pytest.raises(RunFailed, match="from the right interface x_Ib = 0.003 m of the PD band"):
        pdfe.run(near, "schwarz", transport={"solvers": "inproc"})
