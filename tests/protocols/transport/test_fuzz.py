"""Fuzzing a real solver process, and its handler in process: thousands of malformed messages between valid steps
change nothing."""

from __future__ import annotations

import numpy as np
from test_protocol import SHORT, _serve, _stop

from pdfe.cases import load_case
from pdfe.protocols.handler import RequestHandler
from pdfe.protocols.tools.fuzz import fuzz
from pdfe.solvers.factory import build_pd


def _rss_kb(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


#: error codes of docs/protocol.md that every fuzzing run below must provoke (the in-process handler: also unsupported)
CODES = {"bad_frame", "schema", "bad_shape", "non_finite", "bad_layer", "unknown_op", "busy", "out_of_order_step"}


def test_malformed_messages_between_valid_steps_change_nothing(tmp_path):
    p, ep = _serve(tmp_path, "pd")
    try:
        rss0 = _rss_kb(p.pid)
        rep = fuzz(ep, steps=40, malformed=2400, seed=20261215)
        rss1 = _rss_kb(p.pid)
    finally:
        err = _stop(p)
    assert not rep.problems, rep.problems[:5]
    assert rep.malformed >= 2000 and len(rep.valid) == 40
    assert CODES <= set(rep.codes)
    assert rss1 - rss0 < 50_000, (rss0, rss1)  # kB: no growth with the number of messages
    assert "Traceback" not in err
    _replay(rep)
    print(f"{rep.malformed} malformed messages in {rep.seconds:.1f} s, codes {rep.codes}")


def test_malformed_messages_to_the_handler_in_process_change_nothing(caplog):
    """The same fuzzing without a socket or a process: the handler alone (its transport ops unsupported)."""
    handler = RequestHandler(build_pd(load_case("free_vibration", SHORT), "schwarz"))
    rep = fuzz(handler, steps=20, malformed=1000, seed=20261216)
    assert not rep.problems, rep.problems[:5]
    assert rep.malformed >= 1000 and len(rep.valid) == 20
    assert CODES | {"unsupported"} <= set(rep.codes)
    assert not [r for r in caplog.records if r.exc_info]  # clients' errors are log lines, never a traceback
    _replay(rep)


def _replay(rep) -> None:
    """The fuzzer's valid requests on an in-process solver: every output and the final state, bit for bit."""
    s = build_pd(load_case("free_vibration", SHORT), "schwarz")
    for (_step, vals), out in zip(rep.valid, rep.outputs):
        for name, v in vals.items():
            s.set_interface(name, v)
        s.step()
        for name, v in out.items():
            np.testing.assert_array_equal(s.get_interface(name), v)
        s.commit()
    for k, v in s.fields().items():
        np.testing.assert_array_equal(rep.final[k], v, err_msg=k)
