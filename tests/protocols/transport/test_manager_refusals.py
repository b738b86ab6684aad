"""The manager refuses, before any step and naming the right solver, what the document says it must.

Real solver processes on loopback sockets: a solver whose ``dt_critical`` is below its ``dt``
(``deviant_server.py``), CURVE keys that do not match the solver's (named a key mismatch as soon as
the handshake fails, not a silent solver after the hello timeout; exit 2 from ``pdfe run``), and
``relay_link = 'shm'`` with a hand-started solver (the refusal names that solver, and over ipc it gets
its channel). The elapsed times are printed, never asserted.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_protocol import _stop

from pdfe.cases import case_to_toml, load_case
from pdfe.coupling_manager.api import run
from pdfe.coupling_manager.schwarz import CouplingError
from pdfe.protocols import messages as m
from pdfe.protocols.tools.conformance import run_checks
from pdfe.protocols.transport.failure import KeyMismatch
from pdfe.protocols.transport.security import client_keys_from_dir
from pdfe.protocols.transport.zmq_client import ZmqEndpoint

#: ten steps of the bar: a solver that is refused, or a run that proves a link
TINY = [
    "time.t_end=1.5e-6",
    "time.snapshot_times=[]",
    "metrics.tip_windows=[]",
    "coupling.x_interface=0.9",
]
PDFE = str(Path(sys.executable).parent / "pdfe")
DEVIANT = Path(__file__).with_name("deviant_server.py")


@pytest.fixture(scope="module")
def case_path(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("refusals") / "case.toml"
    p.write_text(case_to_toml(load_case("free_vibration", TINY)))
    return p


def _start(cmd: list[str], err_path: Path) -> tuple[subprocess.Popen, str]:
    with open(err_path, "w") as err:
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
    line = p.stdout.readline().strip()
    assert line.startswith("PDFE-SERVING "), (line, err_path.read_text())
    return p, line.split(" ", 1)[1]


def _step_index(endpoint: str) -> int:
    ep = ZmqEndpoint(endpoint, "probe")
    try:
        info, _ = ep.hello()
        ep.request(m.ByeRequest(id=99, session=ep.session))
        return info.step_index
    finally:
        ep.close()


def test_a_solver_whose_dt_critical_is_below_dt_is_refused_before_any_step(case_path):
    p, ep = _start([sys.executable, str(DEVIANT), "dt_critical", "fe", str(case_path)], case_path.parent / "dt.stderr")
    try:
        with pytest.raises(
            CouplingError, match=r"FE solver 'fe-schwarz': dt_critical is 7.5e-08 s, below its dt = 1.5e-07 s"
        ):
            run(load_case("free_vibration", TINY), "schwarz", fe=ep, transport={"solvers": "inproc"})
        assert _step_index(ep) == 0  # refused at the handshake: it never stepped
    finally:
        _stop(p)


def _keys(root: Path, name: str) -> Path:
    d = root / name
    subprocess.run([PDFE, "keys", str(d)], check=True, capture_output=True)
    return d


def test_wrong_curve_keys_are_named_a_key_mismatch(case_path):
    root = case_path.parent
    right, other = _keys(root, "right"), _keys(root, "other")
    wrong_client = root / "wrong-client"  # the solver's server key, but a client key pair it does not accept
    shutil.copytree(other, wrong_client)
    shutil.copy(right / "server.key", wrong_client / "server.key")
    p, ep = _start([PDFE, "serve", "pd", "--case", str(case_path), "--keys", str(right)], root / "keys.stderr")
    case = load_case("free_vibration", TINY)
    try:
        for keys, what in (
            (other, "the solver's public key is not the server key of --keys DIR"),
            (wrong_client, "the solver refused this client's public key"),
            (None, "the solver serves CURVE and the manager was given no keys"),
        ):
            t0 = time.monotonic()
            with pytest.raises(KeyMismatch, match=r"solver 'pd' during 'hello': .*mismatch") as err:
                run(case, "schwarz", pd=ep, transport={"solvers": "inproc", "keys": keys})
            print(f"{keys.name if keys else 'no keys'}: named after {time.monotonic() - t0:.2f} s: {err.value}")
            assert what in str(err.value)
        out = subprocess.run(
            [PDFE, "run", "free_vibration", "--method", "schwarz", "--transport", "inproc", "--pd", ep, "--keys",
             str(other), "--out", str(root / "out"), *sum((["--set", s] for s in TINY), [])],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert out.returncode == 2 and "CURVE key mismatch" in out.stderr, out.stderr  # a user's error: exit 2
        rep = run_checks(ep, client_keys_from_dir(other))  # the conformance kit names it too
        assert [(n, sec) for n, sec, _ in rep.failed()] == [("hello and its info", "§8")], rep.table()
        assert "CURVE key mismatch" in rep.failed()[0][2], rep.table()
        run(case, "schwarz", pd=ep, transport={"solvers": "inproc", "keys": right})  # the right keys couple
    finally:
        _stop(p)


def test_relay_link_shm_names_the_hand_started_solver_that_cannot_have_it(case_path):
    case = load_case("free_vibration", TINY)
    relay = {"solvers": "inproc", "mode": "relay", "relay_link": "shm"}
    p, ep = _start([PDFE, "serve", "pd", "--case", str(case_path)], case_path.parent / "tcp.stderr")
    try:
        with pytest.raises(CouplingError, match=r"relay_link 'shm' needs solver 'pd' to run on this host.*ipc://"):
            run(case, "schwarz", pd=ep, transport=relay)
    finally:
        _stop(p)
    p, ep = _start([PDFE, "serve", "pd", "--case", str(case_path), "--bind", "ipc://"], case_path.parent / "ipc.stderr")
    try:  # the same solver on ipc://: on this host for sure, it gets its shared-memory control channel
        r = run(case, "schwarz", pd=ep, transport=relay)
        assert r.status == "ok" and r.metrics["relay_link"] == "fe:inproc,pd:shm", r.metrics.get("error")
    finally:
        _stop(p)
