"""``pdfe run`` of a case with ``schwarz.adaptive = true`` (docs/adaptive.md): the reduced crack-branching plate whose
PD band starts around the notch tip, through pdfe.run in process and with two solver processes (ZeroMQ, the
repartition op, the direct path set up again after each move): bitwise alike, the adaptations in metrics.json
and run.log, the PD share and PD region in result.npz, the crack tip within delta of full PD's."""

import json

import numpy as np
import pytest

import pdfe
from pdfe.cases import load_case
from pdfe.cli import main

#: the reduced plate of test_adaptive.py: 40 x 16 mm, 4 MPa, the band starting as [-6, 3] mm around the notch tip
REDUCED = [
    "geometry.Lx=0.04",
    "geometry.Ly=0.016",
    "geometry.origin=[-0.02,-0.008]",
    "cracks=[{x0=-0.02,y0=0.0,x1=0.0,y1=0.0}]",
    "time.t_end=1.2e-5",
    "time.snapshot_times=[6e-6,1.2e-5]",
    "loading.tractions=[{edge='top',sigma=4e6},{edge='bottom',sigma=4e6}]",
    "coupling.x_interface=-0.006",
    "coupling.x_interface_right=0.003",
    "schwarz.adaptive=true",
    "schwarz.adapt_margin=0.008",  # several moves on this short plate (the default 16 delta: one, to the edge)
    "schwarz.adapt_threshold=0.004",
]


def reduced(*extra):
    return load_case("crack_branching", REDUCED + list(extra))


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    out = {}
    for solvers in ("inproc", "processes"):
        d = tmp_path_factory.mktemp(solvers) / "run"
        r = pdfe.run(reduced(), "schwarz", transport={"solvers": solvers}, out=d)
        out[solvers] = (r, d)
    return out


def test_over_zeromq_bitwise_in_process(both):
    (a, _), (b, _) = both["inproc"], both["processes"]
    assert a.metrics["transport"] == "inproc" and b.metrics["transport"] == "zmq"
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True), k
    assert a.metrics["adaptations"] == [
        {**m, "seconds": a.metrics["adaptations"][i]["seconds"]} for i, m in enumerate(b.metrics["adaptations"])
    ]


def test_the_adaptations_are_in_metrics_and_the_log_and_the_crack_follows_full_pd(both):
    r, d = both["processes"]
    c = reduced()
    met = json.loads((d / "metrics.json").read_text())
    moves = met["adaptations"]
    assert met["status"] == "ok" and met["n_adaptations"] == len(moves) >= 2
    assert [m["step"] for m in moves] == sorted(m["step"] for m in moves)
    tos = [m["x_right_to"] for m in moves]
    assert all(x is None or x > m["x_right_from"] for x, m in zip(tos, moves))  # the band only grows
    assert all(m["elements"] > 0 and m["pd_nodes_added"] > 0 and abs(m["energy_change_rel"]) < 2e-3 for m in moves)
    assert met["pd_share_initial"] < met["pd_share_final"] <= 1.0
    log = (d / "run.log").read_text()
    assert log.count("adaptation at t =") == len(moves)
    with np.load(d / "result.npz") as z:
        share, region = z["pd_share"], z["pd_region"]
        assert share[0] == met["pd_share_initial"] and share[-1] == met["pd_share_final"]
        assert region.shape == z["damage_pd"].shape and set(np.unique(region)) <= {0.0, 1.0}
        assert region[-1].all() and not region[0].all()  # the first snapshot came before the band reached the edge
        assert np.isnan(z["snap_pd"][0][region[0] == 0]).all()
    assert met["crack_tip_difference_max"] <= c.delta  # full PD on the same grid, SPEC's target
    import meshio

    first = meshio.read(d / "snapshot_pd_000.vtu").point_data["pd_region"]
    assert np.array_equal(first, region[0])  # the PD region in the VTK series too


def test_resume_of_an_adaptive_run_is_refused(both, capsys):
    _, d = both["inproc"]
    assert not (d / "checkpoint.npz").exists()  # an adaptive run writes no restart file
    assert main(["run", "--resume", str(d)]) == 2 and "no checkpoint.npz" in capsys.readouterr().err
    with pytest.raises(ValueError, match="schwarz.adaptive = true"):
        pdfe.run(reduced(), "schwarz", transport={"solvers": "inproc"}, out=d, resume=d)


def test_an_adaptive_case_without_a_band_or_the_direct_path_is_refused():
    c = reduced("coupling.x_interface_right=0.003")
    bad = c.model_copy(update={"coupling": c.coupling.model_copy(update={"x_interface_right": None})})
    with pytest.raises(ValueError, match="x_interface_right"):
        pdfe.run(bad, "schwarz", transport={"solvers": "inproc"})
    with pytest.raises(ValueError, match="runs in mode 'peer'"):  # the relay forced: refused before any step
        pdfe.run(reduced(), "schwarz", transport={"solvers": "inproc", "mode": "relay"})
