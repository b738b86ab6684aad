"""``pdfe run`` of a case with ``schwarz.adaptive = true`` (docs/adaptive.md): the reduced crack-branching plate whose
PD band starts around the notch tip, through pdfe.run in process and with two solver processes (ZeroMQ, the
repartition op, the direct path set up again after each move): bitwise alike, the adaptations in metrics.json
and run.log, the PD share and PD region in result.npz, the crack tip within delta of full PD's."""

import json
import math
import signal

import numpy as np
import pytest
from crack_plates import CRACK_PLATE, LOAD_4MPA

import pdfe
from pdfe.cases import load_case
from pdfe.cli import main

#: the reduced plate of test_adaptive.py: 40 x 16 mm, 4 MPa, the band starting as [-6, 3] mm around the notch tip
REDUCED = [
    *CRACK_PLATE,
    LOAD_4MPA,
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


#: the interrupted runs (transport, the step they stop after; restart files every 40 steps): over ZeroMQ after the
#: moves at 32 and 76 and before the one at 124; in process at 124 itself (its restart file precedes that step's
#: move, to the right edge), and after the last move (PD to the right edge, no right FE any more)
STOPS = {"processes-120": ("processes", 120), "inproc-124": ("inproc", 124), "inproc-160": ("inproc", 160)}


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """Per STOPS entry, the directory of a run stopped as SIGTERM stops it, but by an event: the manager's stop
    request made when that step is committed (no signal timing); its restart file of that step written."""
    from pdfe.coupling_manager.api import RunFailed
    from pdfe.coupling_manager.recording import RunControl

    real, out = RunControl.settled, {}
    for key, (solvers, stop) in STOPS.items():

        def settled(self, step, last=False, stop=stop):
            if step == stop:
                self.request_stop(signal.SIGTERM)
            real(self, step, last)

        d = tmp_path_factory.mktemp(f"stop-{key}") / "run"
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(RunControl, "settled", settled)
            with pytest.raises(RunFailed, match=f"after time step {stop}"):
                pdfe.run(reduced(), "schwarz", transport={"solvers": solvers}, out=d, checkpoint_every=40)
        out[key] = d
    return out


def _same_run(a, b):
    """Every result array and every adaptation (but its wall time) bitwise alike."""
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True), k
    strip = [[{**m, "seconds": 0} for m in r.metrics["adaptations"]] for r in (a, b)]
    assert strip[0] == strip[1] and len(strip[0]) == 3
    for k in ("pd_share_final", "pd_share_mean", "x_interface_right_final", "crack_tip_x_final", "broken_bonds"):
        assert a.metrics[k] == b.metrics[k], k


@pytest.mark.parametrize("key", list(STOPS))
def test_a_run_stopped_after_moves_resumes_bitwise(both, stopped, key, capsys):
    """The restart file of a moved band (both states of the moved shapes, the moves so far): ``pdfe run --resume``
    over ZeroMQ (two fresh solver processes; the moves replayed by the repartition op, then the states set) and
    pdfe.run in process both end bitwise where the uninterrupted run ends."""
    from pdfe.coupling_manager.results import read_result

    (solvers, stop), d = STOPS[key], stopped[key]
    with np.load(d / "checkpoint.npz") as z:
        meta = json.loads(str(z["meta"]))
        moves = z["manager/adapt/moves"]
        before = [m["step"] for m in both[solvers][0].metrics["adaptations"] if m["step"] < stop]
        assert meta["step"] == stop and meta["adaptive"] is True and moves[:, 1].tolist() == before
        x_ib = math.inf if meta["x_interface_right"] is None else meta["x_interface_right"]  # None: the right edge
        assert x_ib == moves[-1, 4] and len(before) >= 2  # x_Ib of the last move
    assert json.loads((d / "metrics.json").read_text())["status"] == "interrupted"
    if solvers == "processes":
        assert main(["run", "--resume", str(d), "--quiet"]) == 0, capsys.readouterr().err
        resumed = read_result(d)
    else:
        resumed = pdfe.run(reduced(), "schwarz", transport={"solvers": solvers}, out=d, overwrite=True, resume=d)
    assert resumed.metrics["resumed_from_step"] == stop and resumed.metrics["status"] == "ok"
    _same_run(both[solvers][0], resumed)
    after = [m for m in resumed.metrics["adaptations"] if m["step"] >= stop]
    assert (d / "run.log").read_text().count("adaptation at t =") == len(after)  # a replayed move is none


def _tampered(src, dst, **change):
    """A copy of the result directory ``src`` whose restart file has the meta entries / arrays of ``change``."""
    import shutil

    shutil.copytree(src, dst)
    with np.load(dst / "checkpoint.npz") as z:
        a = {k: z[k] for k in z.files}
    meta = json.loads(str(a["meta"]))
    for k, v in change.items():
        if k in meta:
            meta[k] = v
        else:
            a[k.replace("__", "/")] = v(a[k.replace("__", "/")]) if callable(v) else v
    a["meta"] = np.array(json.dumps(meta))
    with open(dst / "checkpoint.npz", "wb") as fh:
        np.savez(fh, **a)
    return dst


def _one_move_less(a):
    return a[:-1]


def _shift(m):
    m = m.copy()
    m[0, 4] += 1e-3  # the first move ends elsewhere: the second starts where no move went
    return m


def _at_step(m):
    m = m.copy()
    m[0, 1] = 33  # between two checks (every 4 steps)
    return m


def _elements(m):
    m = m.copy()
    m[0, 5] = 999  # the first move handed 216 elements over
    return m


BAD = {
    "x_Ib": (dict(x_interface_right=0.01), "says x_interface_right = 0.01 m, but its 2 adaptations"),
    "a move's x_Ib": (dict(manager__adapt__moves=_shift), "has adaptation 1 moving x_Ib from"),
    "a move off the checks": (dict(manager__adapt__moves=_at_step), "has adaptation 0 at step 33: valid are"),
    "a move's element count": (dict(manager__adapt__moves=_elements), "made again on the case's solvers it hands 216"),
    "the shapes of fewer moves": (
        dict(
            adaptations=1,
            manager__adapt__moves=_one_move_less,
            manager__adapt__share_t=_one_move_less,
            manager__adapt__share=_one_move_less,
        ),
        "s0/state/a of shape",
    ),
}


@pytest.mark.parametrize("bad", list(BAD))
def test_a_restart_file_whose_moves_or_shapes_do_not_fit_is_refused(stopped, tmp_path, capsys, bad):
    """Nothing of the restart file is trusted: x_Ib, the moves and the states' shapes against the case and the
    replayed solvers; refused with exit 2 naming the field, its value and what is valid; nothing written."""
    change, words = BAD[bad]
    if bad == "the shapes of fewer moves":  # x_Ib of the meta the first move's: consistent, but not the states
        with np.load(stopped["inproc-124"] / "checkpoint.npz") as z:
            change = {**change, "x_interface_right": float(z["manager/adapt/moves"][0, 4])}
    d = _tampered(stopped["inproc-124"], tmp_path / "r", **change)
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    assert main(["run", "--resume", str(d), "--quiet", "--transport", "inproc"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err, err
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before


def test_an_adaptive_case_without_a_band_or_the_direct_path_is_refused():
    c = reduced("coupling.x_interface_right=0.003")
    bad = c.model_copy(update={"coupling": c.coupling.model_copy(update={"x_interface_right": None})})
    with pytest.raises(ValueError, match="x_interface_right"):
        pdfe.run(bad, "schwarz", transport={"solvers": "inproc"})
    with pytest.raises(ValueError, match="runs in mode 'peer'"):  # the relay forced: refused before any step
        pdfe.run(reduced(), "schwarz", transport={"solvers": "inproc", "mode": "relay"})


def test_pdfe_plot_draws_the_pd_region_at_each_adaptation_over_the_damage_and_the_pd_share(both, tmp_path):
    """The adaptive run's figure: one outline of the PD band (x_I to x_Ib over the plate's height) at the start and
    after each adaptation over the final damage, the legend naming each one's time, and the PD share over time;
    150 dpi PNG and PDF, nothing clipped."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    _, d = both["inproc"]
    figs = pdfe.plot(d, tmp_path, name="adapt", reference=False)
    assert len(figs) == 2  # the damage maps and the crack tip, then the PD region
    fig = figs[1]
    met = json.loads((d / "metrics.json").read_text())
    c = reduced()
    ax, ax_s = fig.axes[:2]
    outlines = [ln for ln in ax.get_lines() if ln.get_label().startswith(("start", "adaptation"))]
    assert len(outlines) == met["n_adaptations"] + 1 == 4
    right = [c.coupling.x_interface_right] + [
        m["x_right_to"] or c.geometry.x0 + c.geometry.Lx for m in met["adaptations"]
    ]
    for ln, x_ib, t in zip(outlines, right, [0.0] + [m["t"] for m in met["adaptations"]]):
        xs, ys = ln.get_data()
        assert np.allclose(sorted(set(xs)), [c.coupling.x_interface * 1e3, x_ib * 1e3])  # the notch tip at (0, 0)
        assert np.allclose(sorted(set(ys)), [-8.0, 8.0]) and f"t = {t * 1e6:.2f} us" in ln.get_label()
    legend = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert [ln.get_label() for ln in outlines] == legend[: len(outlines)]
    with np.load(d / "result.npz") as z:
        (share,) = [ln for ln in ax_s.get_lines() if ln.get_label() == "PD share of the nodes"]
        assert np.array_equal(share.get_xdata(), z["pd_share_t"] * 1e6)
        assert np.array_equal(share.get_ydata(), z["pd_share"])
        assert np.array_equal(ax.get_images()[0].get_array().compressed().size, (~np.isnan(z["damage_pd"][-1])).sum())
    with Image.open(tmp_path / "adapt_pd_region.png") as im:
        assert round(im.info["dpi"][0]) == 150 and (tmp_path / "adapt_pd_region.pdf").is_file()
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    texts = [fig._suptitle] + [t for leg in fig.legends for t in leg.get_texts()]
    texts += [t for a in fig.axes for t in (a.title, a.xaxis.label, a.yaxis.label) if t.get_text()]
    for t in texts:  # the titles, axis labels and legend entries all inside the figure
        e = t.get_window_extent(renderer)
        box = fig.bbox
        assert box.x0 - 1 <= e.x0 and e.x1 <= box.x1 + 1 and box.y0 - 1 <= e.y0 and e.y1 <= box.y1 + 1, t.get_text()


def test_seeded_fuzzing_of_the_moves_only_ever_refuses_them(stopped):
    """300 seeded mutations of the adaptive members of a valid restart file (a meta entry, an array's shape, dtype
    or one value): each is accepted unchanged in meaning or refused with ValueError, never another exception."""
    import random

    from pdfe.coupling_manager import checkpoint as ckpt
    from pdfe.coupling_manager.adaptive_restart import moves_of

    cp, case = ckpt.load(stopped["inproc-124"]), reduced()
    good = moves_of(cp, case)
    rng = random.Random(20261222)
    odd = [None, "x", -1, 0, 1e300, math.inf, math.nan, -0.0, 33, 2**63, [1, 2], {"a": 1}, True]
    refused = 0
    for i in range(300):
        meta, man = dict(cp.meta), {k: v.copy() for k, v in cp.manager.items()}
        kind = rng.choice(["meta", "value", "shape", "dtype", "drop"])
        name = rng.choice(["adapt/moves", "adapt/share_t", "adapt/share"])
        if kind == "meta":
            meta[rng.choice(["adaptive", "x_interface_right", "adaptations"])] = rng.choice(odd)
        elif kind == "value":
            a = man[name].reshape(-1)
            a[rng.randrange(a.size)] = rng.choice([v for v in odd if isinstance(v, float | int) and v is not True])
        elif kind == "shape":
            man[name] = np.zeros(tuple(rng.choice([0, 1, 2, 3, 11, 12]) for _ in range(rng.randrange(0, 3))))
        elif kind == "dtype":
            man[name] = man[name].astype(rng.choice([np.int64, np.float32, np.bool_, np.uint8]))
        else:
            del man[name]
        bad = ckpt.Checkpoint(meta, cp.states, cp.histories, manager=man)
        try:
            got = moves_of(bad, case)
        except ValueError:
            refused += 1
            continue
        free = ("seconds", "elements", "pd_nodes_added")  # a wall time; counts the replay compares with its own
        strip = [[{k: v for k, v in m.items() if k not in free} for m in ms] for ms in (got, good)]
        assert strip[0] == strip[1], f"mutation {i} ({kind} {name}) changed the moves it accepted"
    assert refused >= 200


def test_a_solver_process_killed_after_moves_is_named_and_the_run_resumes_bitwise(both, tmp_path, faulty):
    """The PD solver process SIGKILLed when it is about to commit step 100 (after the moves at 32 and 76: its
    solver is the rebuilt band's, its fault kept through both moves): the run ends naming it, every step both
    committed is kept with the restart file of step 80, and ``--resume`` (fresh processes, the two moves replayed)
    ends bitwise where the uninterrupted run ends. The fault is an event (the commit of a step), never a timing."""
    from pdfe.coupling_manager.api import RunFailed
    from pdfe.coupling_manager.results import read_result

    faulty("pd:die@100")
    d = tmp_path / "run"
    with pytest.raises(RunFailed) as err:
        pdfe.run(reduced(), "schwarz", transport={"solvers": "processes"}, pd="faulty", out=d, checkpoint_every=40)
    m = read_result(d).metrics
    assert "solver 'pd'" in str(err.value) and "killed by SIGKILL" in str(err.value)
    assert m["status"] == "failed" and m["last_committed_step"] in (98, 99)
    assert [a["step"] for a in m["adaptations"]] == [32, 76]
    with np.load(d / "checkpoint.npz") as z:
        assert json.loads(str(z["meta"]))["step"] == 80
    faulty("pd:die@100000")
    resumed = pdfe.run(
        reduced(), "schwarz", transport={"solvers": "processes"}, pd="faulty", out=d, overwrite=True, resume=d
    )
    assert resumed.metrics["resumed_from_step"] == 80 and resumed.metrics["status"] == "ok"
    _same_run(both["processes"][0], resumed)
