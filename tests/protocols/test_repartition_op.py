"""The protocol op ``repartition`` (capability ``repartition``; docs/protocol.md): a move of a PD band's right
interface between two solvers, through the request handler in process and over ZeroMQ to two solver processes,
bitwise what solvers/plate/repartition.py does in process; every refusal named and changing nothing."""

import numpy as np
import pytest
from crack_plates import CRACK_PLATE, LOAD_4MPA

from pdfe.cases import load_case
from pdfe.protocols import messages as m
from pdfe.protocols.handler import RequestHandler
from pdfe.protocols.lifecycle import CAP_REPARTITION
from pdfe.protocols.wire import decode_header, encode, map_interface
from pdfe.solvers.plate import repartition as rp
from pdfe.solvers.registry import build_solver

#: the reduced crack-branching plate (40 x 16 mm, 4 MPa) with a PD band [-10, 0] mm, 40 steps in: breaking started
BAND = [*CRACK_PLATE, "coupling.x_interface=-0.01", "coupling.x_interface_right=0.0", LOAD_4MPA]
STEPS = 40
TRANSFER = ("elements", "conn", "nodes", "u", "v", "a")


def band(*extra):
    return load_case("crack_branching", BAND + list(extra))


def maps(fe_x, pd_x):
    """(W_fe, W_pd) from the force layers' coordinates (FE in / PD out, PD in / FE out: the same columns)."""
    from pdfe.coupling_manager.plate_coupling import coincident_pairs

    return coincident_pairs(pd_x, fe_x, 1e-9), coincident_pairs(fe_x, pd_x, 1e-9)


@pytest.fixture(scope="module")
def stepped():
    """The pair in process after STEPS steps (the direct data path's exchange): their states."""
    from pdfe.coupling_manager.adaptive import _maps
    from pdfe.protocols.transport.peer import exchange_steps, run_pair

    c = band()
    fe, pd = build_solver("fe", c, "schwarz"), build_solver("pd", c, "schwarz")
    w_fe, w_pd = _maps(fe, pd)
    run_pair(
        exchange_steps(fe, "zone_force", "zone_force_in", w_fe, 1, STEPS),
        exchange_steps(pd, "zone_force", "zone_force_in", w_pd, 1, STEPS),
    )
    assert pd.energies()["fracture"] > 0
    return c, fe.export_state(), pd.export_state()


def fresh(stepped):
    c, s_fe, s_pd = stepped
    fe, pd = build_solver("fe", c, "schwarz"), build_solver("pd", c, "schwarz")
    fe.import_state({k: v.copy() for k, v in s_fe.items()})
    pd.import_state({k: v.copy() for k, v in s_pd.items()})
    return c, fe, pd


def moved_in_process(stepped, x_right):
    """The move by the functions of solvers/plate/repartition.py: (fe, pd) after it."""
    from pdfe.coupling_manager.adaptive import _maps

    c, fe, pd = fresh(stepped)
    tr = rp.offer(fe, c, x_right)
    pd2, _ = rp.accept(pd, c, tr)
    fe2, _ = rp.commit(fe, c, tr)
    rp.settle(fe2, pd2, *_maps(fe2, pd2))
    return fe2, pd2


class HandlerClient:
    """Frames through a RequestHandler in this process (a transport's part), with a session."""

    def __init__(self, solver):
        self.h = RequestHandler(solver)
        self.ids = iter(range(1, 10**6))
        head, arr = self.call(m.HelloRequest(id=0, protocol_version=2, client="test"))
        self.session, self.caps = head["session"], head["capabilities"]

    def call(self, req, arrays=None):
        head, arr = decode_header(self.h.handle(b"client", encode(req, arrays or {})), 1 << 30)
        return head, arr

    def repartition(self, phase, step, x_right, arrays=None):
        req = m.RepartitionRequest(id=next(self.ids), session=self.session, phase=phase, step=step, x_right=x_right)
        return self.call(req, arrays)


def _move(fe_c, pd_c, x_right, step=STEPS):
    """offer, accept, commit, settle through two clients; each phase's reply header must be ok."""
    head, tr = fe_c.repartition("offer", step, x_right)
    assert head["ok"], head
    head_pd, out_pd = pd_c.repartition("accept", step, x_right, tr)
    head_fe, out_fe = fe_c.repartition("commit", step, x_right, tr)
    assert head_pd["ok"] and head_fe["ok"], (head_pd, head_fe)
    fi, pi = head_fe["info"]["layers"], head_pd["info"]["layers"]
    fx = out_fe["x"][fi["zone_force_in"]["nodes"]]
    px = out_pd["x"][pi["zone_force_in"]["nodes"]]
    w_fe, w_pd = maps(fx, px)
    assert fe_c.repartition("settle", step, x_right, {"force": map_interface(w_fe, out_pd["force"])})[0]["ok"]
    assert pd_c.repartition("settle", step, x_right, {"force": map_interface(w_pd, out_fe["force"])})[0]["ok"]
    return out_fe, out_pd


def test_the_capability_is_a_band_solvers_only():
    c = band()
    assert CAP_REPARTITION in HandlerClient(build_solver("fe", c, "schwarz")).caps
    one_sided = load_case("crack_branching", [b for b in BAND if "x_interface_right" not in b])
    client = HandlerClient(build_solver("pd", one_sided, "schwarz"))
    assert CAP_REPARTITION not in client.caps
    head, _ = client.repartition("offer", 0, 0.006)
    assert head["code"] == "unsupported" and "interface is fixed" in head["message"]


def test_through_the_handler_bitwise_the_in_process_move(stepped):
    c, fe, pd = fresh(stepped)
    fe_c, pd_c = HandlerClient(fe), HandlerClient(pd)
    out_fe, out_pd = _move(fe_c, pd_c, 0.006)
    fe2, pd2 = moved_in_process(stepped, 0.006)
    for got, want in ((fe, fe2), (pd, pd2)):  # the handlers' solvers became the moved ones
        a, b = got.fields(), want.fields()
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
        assert got.energies() == want.energies()
    assert np.array_equal(out_pd["x"], pd2.x) and pd_c.h.info.n_nodes == pd2.x.shape[0]
    # the next move starts from the moved band: the interface only grows
    head, _ = fe_c.repartition("offer", STEPS, 0.004)
    assert head["code"] == "bad_transfer" and "only grows" in head["message"]


def _state(s):
    return {k: v.copy() for k, v in s.export_state().items()}


@pytest.mark.parametrize(
    "phase_to, spoil, code, match",
    [
        (
            "pd",
            lambda t: t.update(elements=np.concatenate([t["elements"][:-1], t["elements"][:1]])),
            "bad_transfer",
            "twice",
        ),
        ("pd", lambda t: t["nodes"].__setitem__((0, 1), 0.5), "bad_transfer", "outside the plate"),
        ("pd", lambda t: t.update(u=t["u"][:-1]), "bad_transfer", "u has shape"),
        ("pd", lambda t: t.pop("a"), "bad_shape", "takes arrays"),
        ("pd", lambda t: t["v"].__setitem__((2, 0), np.inf), "non_finite", "finite"),
        ("pd", lambda t: t.update(conn=t["conn"] + 0.5), "bad_transfer", "whole numbers"),
        ("fe", lambda t: t.update(elements=t["elements"] + 1), "bad_transfer", "are not the"),
    ],
)
def test_a_bad_transfer_is_refused_named_and_changes_nothing(stepped, phase_to, spoil, code, match):
    c, fe, pd = fresh(stepped)
    fe_c, pd_c = HandlerClient(fe), HandlerClient(pd)
    before = _state(fe), _state(pd)
    head, tr = fe_c.repartition("offer", STEPS, 0.006)
    tr = {k: v.copy() for k, v in tr.items()}
    spoil(tr)
    client, phase = (pd_c, "accept") if phase_to == "pd" else (fe_c, "commit")
    head, _ = client.repartition(phase, STEPS, 0.006, tr)
    assert not head["ok"] and head["code"] == code and match in head["message"], head
    after = _state(fe), _state(pd)
    for x, y in zip(before, after):
        assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
    assert fe_c.h.info.n_nodes == fe.x.shape[0] and fe.dt_critical == fe_c.h.info.dt_critical


def test_a_phase_out_of_order_is_refused(stepped):
    c, fe, pd = fresh(stepped)
    fe_c, pd_c = HandlerClient(fe), HandlerClient(pd)
    assert pd_c.repartition("offer", STEPS, 0.006)[0]["code"] == "bad_transfer"  # the FE side's phase
    assert fe_c.repartition("offer", STEPS - 1, 0.006)[0]["code"] == "out_of_order_step"
    assert fe_c.repartition("settle", STEPS, 0.006, {"force": np.zeros((3, 2))})[0]["code"] == "bad_transfer"
    head, _ = fe_c.repartition("offer", STEPS, 0.006, {"u": np.zeros((2, 2))})
    assert head["code"] == "bad_shape"


def test_over_zeromq_bitwise_the_in_process_move(stepped, tmp_path):
    """Two solver processes (pdfe serve), their state set to the stepped pair's, moved by the op: every field and
    energy bitwise the in-process move's; a refused transfer over the wire changes nothing there either."""
    from pdfe.coupling_manager.launch import solver_endpoints
    from pdfe.protocols.transport.options import TransportOptions

    c, s_fe, s_pd = stepped
    fe2, pd2 = moved_in_process(stepped, 0.006)
    with solver_endpoints(c, {"fe": "fe", "pd": "pd"}, TransportOptions()) as (fe, pd, _):
        assert type(fe).__name__ == type(pd).__name__ == "ZmqEndpoint"
        for ep, st in ((fe, s_fe), (pd, s_pd)):
            info, caps = ep.hello()
            assert CAP_REPARTITION in caps
            ep.state_set(STEPS, st)

        class Wire:
            def __init__(self, ep):
                self.ep = ep

            def repartition(self, phase, step, x_right, arrays=None):
                req = m.RepartitionRequest(**self.ep._s(), phase=phase, step=step, x_right=x_right)
                self.ep.send(req, arrays or {}, step, None)
                try:
                    head, arr = self.ep.recv(m.RepartitionReply)
                except Exception as err:  # an error reply: its code and message
                    return {"ok": False, "code": getattr(err, "code", ""), "message": str(err)}, {}
                return head.model_dump(), arr

        fw, pw = Wire(fe), Wire(pd)
        before = pd.state_get(STEPS)
        _, tr = fw.repartition("offer", STEPS, 0.006)
        bad = {k: v.copy() for k, v in tr.items()}
        bad["elements"][-1] = bad["elements"][0]
        head, _ = pw.repartition("accept", STEPS, 0.006, bad)
        assert not head["ok"] and "twice" in head["message"]
        after = pd.state_get(STEPS)
        assert all(np.array_equal(before[k], after[k]) for k in before)
        _move(fw, pw, 0.006)
        for ep, want in ((fe, fe2), (pd, pd2)):
            a, b = ep.fields(), want.fields()
            assert all(np.array_equal(a[k], b[k]) for k in b)


@pytest.mark.parametrize("kind", ["fe", "pd"])
def test_a_band_solver_passes_the_conformance_kit_with_its_repartition_checks(kind):
    """pdfe conformance's checks in process on a band case's solvers: the common ones and the repartition
    refusals (a phase at another step, arrays a phase does not take, a settle without a move, a shrinking move)."""
    from pdfe.protocols.tools.conformance import run_checks

    rep = run_checks(RequestHandler(build_solver(kind, band(), "schwarz")))
    # every check passes, the PD side's fields with a breaking solver's damage and fracture (protocol section 8)
    assert rep.ok, rep.table()
    assert ("repartition refuses what does not fit, changing nothing", "§8", True, "") in rep.rows
