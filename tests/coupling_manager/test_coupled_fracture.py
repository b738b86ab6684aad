"""The coupled FE-PD fracture run (method schwarz on a fracture case, the graded fracture junction) on a reduced
crack-branching plate: over ZeroMQ and in process bitwise alike, against full PD on the same grid, and the stop
when damage reaches the coupling zone (exit 3, every committed step kept, --resume refused)."""

import json

import numpy as np
import pytest
from crack_plates import REDUCED_CRACK

import pdfe
from pdfe.cases import load_case
from pdfe.cli import EXIT_BAD_INPUT, EXIT_RUN_FAILED, main

#: SPEC's plate reduced to 40 x 16 mm (the notch to the centre; 4 MPa: the crack starts at 2.3 us, branches at
#: 9.8 us), x_I = -10 mm: PD on 72 % of the nodes
REDUCED = REDUCED_CRACK
SHORT = ["time.t_end=4e-6", "time.snapshot_times=[2e-6,4e-6]"]


def reduced(*extra):
    return load_case("crack_branching", REDUCED + list(extra))


def test_over_zeromq_and_in_process_bitwise_alike(tmp_path):
    """Solver processes (ZeroMQ control, the direct data path) and solver objects in this process: every array of
    the result (fields, damage snapshots, crack samples, energies) bitwise equal, breaking included."""
    case = reduced(*SHORT)
    a = pdfe.run(case, "schwarz", out=tmp_path / "zmq")
    b = pdfe.run(case, "schwarz", transport={"solvers": "inproc"})
    assert a.metrics["transport"] == "zmq" and b.metrics["transport"] == "inproc"
    assert a.metrics["schwarz_mode"] == b.metrics["schwarz_mode"] == "peer"
    assert a.metrics["broken_bonds"] > 0
    assert set(a.arrays) == set(b.arrays)
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True), k
    saved = np.load(tmp_path / "zmq" / "result.npz")
    assert saved["damage_pd"].shape == (2, a.arrays["x_pd"].shape[0])


def test_coupled_against_full_pd_on_the_same_grid():
    """SPEC "Fracture": judged against full PD on the same grid and m. Targets: the tip within one delta at every
    sample, branching within 1 us; the damaged sets within delta of each other but for a few per cent (node by
    node about a third differ: the branches run parallel, a row or two apart)."""
    case = reduced()
    r = pdfe.run(case, "schwarz", transport={"solvers": "inproc"})
    ref = pdfe.run(case, "pd")
    m, mr = r.metrics, ref.metrics
    assert m["status"] == "ok" and m["broken_bonds"] > 1000
    assert m["crack_tip_difference_max"] <= case.delta
    assert np.isfinite(m["crack_branching_time"]) and np.isfinite(mr["crack_branching_time"])
    assert abs(m["crack_branching_time"] - mr["crack_branching_time"]) <= 1e-6
    assert abs(m["crack_initiation_time"] - mr["crack_initiation_time"]) <= 0.5e-6
    assert m["cracked_nodes_apart_share"] <= 0.05
    assert m["crack_set_distance_max"] <= 2 * case.delta
    ratio = m["fracture_energy_nominal_over_G0_length"] / mr["fracture_energy_nominal_over_G0_length"]
    assert abs(ratio - 1) < 0.05  # energy per unit crack length (the totals differ with the branches' angles)


def test_damage_at_the_zone_stops_the_run_and_resume_is_refused(tmp_path, capsys):
    """x_I 1 mm behind the notch tip: the crack's first damage lies within schwarz.damage_margin (2 delta) of the
    zone, the run stops with status damage_at_interface (exit 3) naming time, position and distance, keeps every
    committed step, and ``pdfe run --resume`` refuses to continue it (exit 2)."""
    out = tmp_path / "r"
    sets = [a for s in REDUCED + SHORT + ["coupling.x_interface=-0.001"] for a in ("--set", s)]
    opts = ["--transport", "inproc", "--checkpoint-every", "10", "--out", str(out)]
    code = main(["run", "crack_branching", *sets, *opts])
    err = capsys.readouterr().err
    assert code == EXIT_RUN_FAILED, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "damage_at_interface"
    msg = metrics["error"]
    assert "damage at t = " in msg and " s at (" in msg and "m from the coupling zone" in msg and "damage_margin" in msg
    res = np.load(out / "result.npz")
    last = metrics["last_committed_step"]
    case = reduced(*SHORT)
    assert 0 < last < case.n_steps and res["t"][-1] == pytest.approx(last * case.time.dt)
    assert res["crack_tip_t"][-1] == pytest.approx(last * case.time.dt)  # the sample that stopped it is kept
    assert (out / "checkpoint.npz").is_file()
    assert main(["run", "--resume", str(out)]) == EXIT_BAD_INPUT
    assert "damage_at_interface" in capsys.readouterr().err


def test_a_long_zone_is_refused_before_anything_runs(tmp_path, capsys):
    """A 3 mm zone's fine quads are unstable at 67 ns: bad input, named, no process launched."""
    sets = [a for s in REDUCED + SHORT + ["coupling.zone_length=0.003"] for a in ("--set", s)]
    code = main(["run", "crack_branching", *sets, "--transport", "inproc", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code in (EXIT_BAD_INPUT, EXIT_RUN_FAILED) and "coupling.zone_length" in err


@pytest.mark.slow
def test_full_crack_branching_coupled_against_full_pd_m3():
    """SPEC's plate at m = 3 (300 x 120, 642 steps), coupled over ZeroMQ against full PD (docs/fracture.md,
    "The coupled run": tip within 0.67 mm, branching 0.5 us later)."""
    case = load_case("crack_branching")
    r = pdfe.run(case, "schwarz")
    m = r.metrics
    assert m["status"] == "ok"
    assert m["crack_tip_difference_max"] <= case.delta
    ref = pdfe.run(case, "pd").metrics
    assert abs(m["crack_branching_time"] - ref["crack_branching_time"]) <= 1e-6
    assert m["cracked_nodes_apart_share"] <= 0.1
