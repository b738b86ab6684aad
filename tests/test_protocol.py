"""The solver server over a real socket: handshake, errors that keep it serving, no double steps."""

import msgpack
import numpy as np
import pytest
import zmq

from pdfe.cases.loader import case_to_toml, load_case
from pdfe.coupling_manager.launch import launch_solver
from pdfe.protocols import messages as m
from pdfe.protocols.wire import decode_header, encode


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("srv")
    case_path = d / "case.toml"
    case_path.write_text(case_to_toml(load_case("free_vibration")))
    la = launch_solver("pd", case_path, "pd", d)
    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, 10000)
    sock.connect(la.endpoint)
    yield sock, la
    sock.close(0)
    la.stop()


def _ask(sock, frames):
    sock.send_multipart(frames)
    header, arrays = decode_header(sock.recv_multipart())
    return header, {k: v.copy() for k, v in arrays.items()}


def _raw(sock, obj):
    return _ask(sock, [msgpack.packb(obj)])


def test_errors_are_replied_and_the_server_keeps_serving(server):
    sock, la = server
    h, _ = _ask(sock, [b"\xc1 not msgpack"])
    assert h["ok"] is False and h["code"] == "bad_frame"
    h, _ = _raw(sock, [1, 2, 3])
    assert h["code"] == "bad_frame" and "map" in h["message"]
    h, _ = _raw(sock, {"op": "advance", "id": 1, "step": 1})
    assert h["code"] == "not_ready" and "hello" in h["message"]
    h, _ = _raw(sock, {"op": "hello", "id": 2, "protocol_version": 99})
    assert h["code"] == "version_mismatch" and "99" in h["message"] and "1" in h["message"]
    h, _ = _raw(sock, {"op": "teleport", "id": 3})
    assert h["code"] == "unknown_op" and "advance" in h["message"]
    h, _ = _raw(sock, {"op": "hello", "id": 4, "surprise": True})
    assert h["code"] == "schema" and "surprise" in h["message"]
    # a data frame that does not match its declared shape
    h, _ = _ask(sock, [msgpack.packb({"op": "hello", "id": 5, "arrays": {"w": [3]}}), b"12345"])
    assert h["code"] == "bad_frame"
    h, _ = _ask(sock, encode(m.HelloRequest(id=6)))
    assert h["ok"] and h["info"]["kind"] == "pd" and "peer-explicit" in h["capabilities"]
    assert la.process.poll() is None


def test_out_of_order_bad_layer_and_replayed_requests(server):
    sock, _ = server
    h, _ = _ask(sock, encode(m.HelloRequest(id=10)))
    n_in = len(h["info"]["layers"]["gamma1"]["nodes"])
    h, _ = _ask(sock, encode(m.AdvanceRequest(id=11, step=5, iter=1)))
    assert h["code"] == "out_of_order_step" and "expected step 1" in h["message"]
    h, _ = _ask(sock, encode(m.AdvanceRequest(id=12, step=1, iter=1), {"gamma1": np.zeros(n_in + 2)}))
    assert h["code"] == "bad_layer"
    h, _ = _ask(sock, encode(m.AdvanceRequest(id=13, step=1, iter=1, outputs=["nope"])))
    assert h["code"] == "bad_layer"
    g1 = np.linspace(0, 1e-4, n_in)
    req = encode(m.AdvanceRequest(id=14, step=1, iter=1, outputs=["to_fe"]), {"gamma1": g1})
    h1, a1 = _ask(sock, req)
    h2, a2 = _ask(sock, req)  # a client that lost the reply asks again: the cached reply, not a second step
    assert h1 == h2 and np.array_equal(a1["to_fe"], a2["to_fe"])
    c1, _ = _ask(sock, encode(m.CommitRequest(id=15, step=1)))
    c2, _ = _ask(sock, encode(m.CommitRequest(id=15, step=1)))
    assert c1["ok"] and c1 == c2 and c1["step"] == 1  # committed once
    h, _ = _ask(sock, encode(m.CommitRequest(id=16, step=1)))
    assert h["ok"] and h["id"] == 16 and h["step"] == 1  # same (op, step, iter): still committed once
    h, _ = _ask(sock, encode(m.CommitRequest(id=17, step=3)))
    assert h["code"] == "out_of_order_step"
    f, arrays = _ask(sock, encode(m.FieldsRequest(id=19)))
    assert f["ok"] and set(arrays) == {"x", "u", "v", "a"}
    hist, arr = _ask(sock, encode(m.HistoryRequest(id=18)))
    assert arr["t"].size == 2 and arr["step"].tolist() == [0.0, 1.0]


def test_serve_over_ipc_and_exit_cleanly_on_sigterm(tmp_path):
    import signal
    import subprocess
    import sys

    case_path = tmp_path / "case.toml"
    case_path.write_text(case_to_toml(load_case("free_vibration")))
    ep = f"ipc://{tmp_path}/fe.sock"
    p = subprocess.Popen(
        [sys.executable, "-m", "cli", "serve", "fe", "--case", str(case_path), "--bind", ep],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert p.stdout.readline().strip() == f"PDFE-SERVING {ep}"
        sock = zmq.Context.instance().socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, 10000)
        sock.connect(ep)
        h, _ = _ask(sock, encode(m.HelloRequest(id=1)))
        assert h["info"]["kind"] == "fe" and set(h["info"]["layers"]) == {"gamma2", "to_pd"}
        sock.close(0)
        p.send_signal(signal.SIGTERM)
        assert p.wait(5) == 0
    finally:
        if p.poll() is None:
            p.kill()


def test_layout_mismatch_is_refused_naming_what_differs():
    import logging

    from pdfe.coupling_manager.endpoints import InprocEndpoint
    from pdfe.coupling_manager.schwarz import CouplingError, SchwarzCoupling
    from pdfe.solvers.factory import build_fe, build_pd

    case = load_case("free_vibration")
    fe, pd = build_fe(case, "schwarz", dt=1e-7), build_pd(case, "schwarz")
    with pytest.raises(CouplingError) as err:
        SchwarzCoupling(case, InprocEndpoint(fe, "fe"), InprocEndpoint(pd, "pd"), fe.describe(), pd.describe(), logging.getLogger("t"))
    assert "1e-07" in str(err.value) and "1.5e-07" in str(err.value)
    ref = build_pd(case)  # the whole-bar reference declares no layers
    with pytest.raises(CouplingError) as err:
        SchwarzCoupling(case, InprocEndpoint(build_fe(case, "schwarz"), "fe"), InprocEndpoint(ref, "pd"),
                        build_fe(case, "schwarz").describe(), ref.describe(), logging.getLogger("t"))
    assert "exactly one input layer" in str(err.value)


def test_a_third_party_package_adds_a_solver_kind_through_entry_points(tmp_path):
    """A package that declares [pdfe.solvers] mykind = ... is served by `pdfe serve mykind`."""
    import os
    import subprocess
    import sys

    (tmp_path / "myplugin.py").write_text(
        "from solvers.factory import build_fe\n"
        "def build(case, role):\n"
        "    s = build_fe(case, role, name='plugin-fe')\n"
        "    s.kind = 'mykind'\n"
        "    return s\n"
    )
    dist = tmp_path / "myplugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: myplugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[pdfe.solvers]\nmykind = myplugin:build\n")
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    p = subprocess.Popen(
        [sys.executable, "-m", "cli", "serve", "mykind", "--case", "free_vibration"],
        stdout=subprocess.PIPE, text=True, env=env,
    )
    try:
        line = p.stdout.readline().strip()
        assert line.startswith("PDFE-SERVING tcp://127.0.0.1:")
        sock = zmq.Context.instance().socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, 10000)
        sock.connect(line.split()[1])
        h, _ = _ask(sock, encode(m.HelloRequest(id=1)))
        assert h["info"]["kind"] == "mykind" and h["info"]["name"] == "plugin-fe"
        sock.close(0)
    finally:
        p.terminate()
        p.wait(5)
    out = subprocess.run([sys.executable, "-m", "cli", "serve", "nokind", "--case", "free_vibration"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "nokind" in out.stderr and "fe" in out.stderr
