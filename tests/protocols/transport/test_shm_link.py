"""The shared-memory peer link (capability peer-shm) between real processes: bitwise frames, no lost
wake-ups, failures named, nothing from the wire created or unlinked, coupled runs bitwise equal.

Every test is driven by events (lines the peer process prints, a kill the test sends): no sleeps,
no timed assertions. The only clocks are guards (a peer that never answers fails the test instead
of hanging it) and the link's own timeout in the hung-peer test.
"""

from __future__ import annotations

import os
import platform
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq

from pdfe.cases import case_to_toml, load_case
from pdfe.coupling_manager.api import run
from pdfe.protocols import messages as m
from pdfe.protocols.transport import shm_link
from pdfe.protocols.transport.peer import PeerFailure
from pdfe.protocols.transport.shm_link import ENDPOINT_RE, ShmPeerLink, make_fences, shm_available
from pdfe.protocols.transport.zmq_peer import PeerLink
from pdfe.protocols.wire import decode_header, encode

sys.path.insert(0, str(Path(__file__).parent))
from shm_peer import row, values  # noqa: E402

pytestmark = pytest.mark.skipif(not shm_available(), reason="the shared-memory link needs Linux with a memory fence")
PEER = str(Path(__file__).parent / "shm_peer.py")
PDFE = str(Path(sys.executable).parent / "pdfe")
GUARD_S = 120.0  # a broken link fails the test after this instead of hanging it
FENCES = ["membarrier"] + (["tso-lock"] if platform.machine().lower() in ("x86_64", "amd64") else [])
PROBES = 2
SHORT = ["time.t_end=3e-4", "time.snapshot_times=[3e-4]", "metrics.tip_windows=[]"]


def _start(*args: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, PEER, *args], stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    p.lines = queue.Queue()  # every line the peer prints, read by a thread (no select on a buffered pipe)
    threading.Thread(target=lambda: [p.lines.put(x.strip()) for x in p.stdout], daemon=True).start()
    return p


def _expect(p: subprocess.Popen, word: str) -> list[str]:
    try:
        line = p.lines.get(timeout=GUARD_S)
    except queue.Empty:
        p.kill()
        raise AssertionError("peer printed nothing") from None
    assert line.startswith(word), f"peer said {line!r}, expected {word} ..."
    return line.split()


def _created(timeout_s: float = 30.0, **kw) -> ShmPeerLink:
    link = ShmPeerLink.create(capacity=8 + 4 + PROBES, **kw)
    link.configure((8, 1), (8, 1), PROBES, PROBES, timeout_s)
    return link


def _exchange(link, steps: int, first: int = 1) -> list[np.ndarray]:
    """This side of the peer script's exchange: send values(1, s), check arrivals are values(2, s) with their rows."""
    out = []
    for s in range(first, first + steps):
        link.send(s, values(1, s, 8), row(1, s, PROBES))
        got = link.recv(s)
        assert got.tobytes() == values(2, s, 8).tobytes(), f"values differ at step {s}"
        assert link.peer_rows[-1].tobytes() == row(2, s, PROBES).tobytes(), f"row differs at step {s}"
        out.append(np.concatenate([got.ravel(), link.peer_rows[-1]]))
    return out


def _segments() -> set[str]:
    """pdfe link names in /dev/shm (this module's links never put one there; other tools' may)."""
    return {n for n in os.listdir("/dev/shm") if n.startswith("pdfe-")} if os.path.isdir("/dev/shm") else set()


def _mapped_by(pid: int) -> set[str]:
    """The pdfe link segments (memory files ``pdfe-<hex>``) that process ``pid`` has mapped or holds open."""
    names = set()
    try:
        with open(f"/proc/{pid}/maps") as fh:
            names |= set(re.findall(r"/memfd:(pdfe-[0-9a-f]{16})", fh.read()))
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                names |= set(re.findall(r"/memfd:(pdfe-[0-9a-f]{16})", os.readlink(f"/proc/{pid}/fd/{fd}")))
            except OSError:
                pass
    except OSError:
        pass
    return names


def _attached(link: ShmPeerLink, **kw) -> ShmPeerLink:
    """The other end of ``link`` in this process: attached in a thread while this one accepts (the attacher waits
    for the segment the creator passes when it accepts)."""
    out: list = []
    t = threading.Thread(target=lambda: out.append(type(link).attach(link.endpoint, connect_timeout_s=GUARD_S, **kw)))
    t.start()
    try:
        assert link.accept_peer(GUARD_S)
    finally:
        t.join(GUARD_S)
    assert out, "the attach failed"
    return out[0]


@pytest.mark.parametrize("fence", FENCES)
def test_frames_arrive_bitwise_with_their_rows(fence):
    link = _created(fence=fence)
    assert ENDPOINT_RE.match(link.endpoint)
    p = _start("attach", link.endpoint, "3000", f"fence={fence}", f"probes={PROBES}")
    try:
        _exchange(link, 3000)
        assert _expect(p, "DONE")[1] == "3000"
        h = link.peer_history(100)
        assert h["step"][0] == 100 and h["step"][-1] == 2999 and h["probes"].shape == (2900, PROBES)
    finally:
        link.close()
        p.wait(GUARD_S)
    assert p.returncode == 0


def test_same_frames_as_the_zeromq_pair_path(tmp_path):
    """The same exchange over ShmPeerLink and over PeerLink (PAIR, ipc): bitwise the same on both sides."""
    steps = 500
    link = _created()
    p = _start("attach", link.endpoint, str(steps), "print=1")
    try:
        shm_here = _exchange(link, steps)
        _expect(p, "DONE")
        shm_there = _expect(p, "RECEIVED")[1]
    finally:
        link.close()
        p.wait(GUARD_S)
    sock = zmq.Context.instance().socket(zmq.PAIR)
    sock.bind(f"ipc://{tmp_path}/peer.ipc")
    z = PeerLink(sock)
    z.configure((8, 1), (8, 1), PROBES, PROBES, GUARD_S)
    p = _start("connect", f"ipc://{tmp_path}/peer.ipc", str(steps), "print=1", "link=zmq")
    try:
        zmq_here = _exchange(z, steps)
        _expect(p, "DONE")
        zmq_there = _expect(p, "RECEIVED")[1]
    finally:
        z.close()
        p.wait(GUARD_S)
    assert np.concatenate(shm_here).tobytes() == np.concatenate(zmq_here).tobytes()
    assert shm_there == zmq_there


@pytest.mark.parametrize("fence", FENCES)
@pytest.mark.parametrize("spin", [0.0, 2e-6])
@pytest.mark.parametrize("steps", [2500, pytest.param(10000, marks=pytest.mark.slow)])
def test_no_lost_wakeup_under_stress(fence, spin, steps):
    """Every wait takes the sleep path (spin 0) or races it (2 us spins): all the exchanges (2,500 in the default
    suite, the 10,000 of the study with -m slow) complete and no blocking wait ever ends by its 60 s slice with the
    frame already there."""
    link = _created(fence=fence, spin_max_s=spin, sleep_slice_s=60.0, spin_grow_s=0.0)
    p = _start("attach", link.endpoint, str(steps), f"fence={fence}", f"spin={spin}", "slice=60", "grow=0")
    try:
        _exchange(link, steps)
        done = _expect(p, "DONE")
    finally:
        link.close()
        p.wait(GUARD_S)
    assert link.stats["lost_wakeups"] == 0 and done[2] == "0"
    assert link.stats["sleeps"] > 0 and int(done[3]) > 0  # the blocking path was exercised


def test_killed_peer_is_reported_at_once_naming_the_step():
    link = _created()  # peer timeout 30 s: the error below comes from the closed socket, not a timeout
    p = _start("attach", link.endpoint, "50", "then=hold")
    try:
        _exchange(link, 50)
        _expect(p, "DONE")
        p.kill()
        p.wait(GUARD_S)
        link.send(51, values(1, 51, 8), row(1, 51, PROBES))
        with pytest.raises(PeerFailure) as err:
            link.recv(51)
        assert err.value.code == "peer_gone" and "step 51" in str(err.value) and "is gone" in str(err.value)
    finally:
        link.close()


def test_killed_creator_is_reported_to_the_waiting_attacher():
    c = _start("create", "-", "20", "then=hold", "seed_out=1", "seed_in=2")
    a = None
    try:
        endpoint = _expect(c, "ENDPOINT")[1]
        a = _start("attach", endpoint, "20", "then=wait")
        _expect(c, "DONE")
        _expect(a, "DONE")
        c.kill()
        words = _expect(a, "ERROR")
        assert words[1] == "peer_gone" and "step 21" in " ".join(words)
        assert endpoint[len("shm://") :] not in _segments()
    finally:
        for p in (c, a):
            if p is not None:
                p.kill()
                p.wait(GUARD_S)


def test_creator_killed_before_anyone_attached_leaves_nothing_behind():
    """The segment is a memory file with no name anywhere: the kernel frees it with its creator; an attach
    finds nothing listening (peer_gone)."""
    c = _start("create", "-", "1")
    try:
        endpoint = _expect(c, "ENDPOINT")[1]
        name = endpoint[len("shm://") :]
        assert name in _mapped_by(c.pid) and name not in _segments()
        c.kill()
        c.wait(GUARD_S)
        with pytest.raises(PeerFailure) as err:
            ShmPeerLink.attach(endpoint)
        assert err.value.code == "peer_gone"
    finally:
        c.kill()
        c.wait(GUARD_S)


def test_clean_close_is_reported_as_such():
    link = _created()
    p = _start("attach", link.endpoint, "10", "then=exit")
    try:
        _exchange(link, 10)
        _expect(p, "DONE")
        p.wait(GUARD_S)
        with pytest.raises(PeerFailure) as err:
            link.recv(11)
        assert err.value.code == "peer_gone" and "closed the link after its step 10" in str(err.value)
    finally:
        link.close()


def test_hung_peer_times_out_naming_the_step():
    link = _created()  # a long timeout while the peer starts, attaches and exchanges
    p = _start("attach", link.endpoint, "5", "then=hold")
    try:
        _exchange(link, 5)
        _expect(p, "DONE")
        link.set_timeout(0.3)  # then a short one: the peer is stopped, only the timeout can end the wait
        os.kill(p.pid, signal.SIGSTOP)
        with pytest.raises(PeerFailure) as err:
            link.recv(6)
        assert err.value.code == "peer_timeout" and "step 6" in str(err.value)
    finally:
        p.kill()
        os.kill(p.pid, signal.SIGCONT) if p.poll() is None else None
        p.wait(GUARD_S)
        link.close()


@pytest.mark.parametrize(
    "bad,words,code",
    [
        ("n_out=5", "with 12 numbers; expected step 1 with 15", "peer_error"),
        ("bad=nan", "the peer's frame for step 1 holds non-finite values", "unstable"),
        ("bad=step", "frame for step 2.0 with 15 numbers; expected step 1", "peer_error"),
    ],
)
def test_bad_frames_are_refused_naming_the_step(bad, words, code):
    link = ShmPeerLink.create(capacity=12 + PROBES)
    link.configure((8, 1), (8, 1), PROBES, PROBES, 30.0)
    p = _start("attach", link.endpoint, "3", bad, "then=exit")
    try:
        link.send(1, values(1, 1, 8), row(1, 1, PROBES))
        with pytest.raises(PeerFailure) as err:
            link.recv(1)
        assert err.value.code == code and words in str(err.value), str(err.value)
    finally:
        link.close()
        p.kill()
        p.wait(GUARD_S)


def test_frames_larger_than_the_slots_are_refused_before_anything_changes():
    link = ShmPeerLink.create(capacity=8)
    try:
        with pytest.raises(ValueError, match="do not fit the link's slots of 8 values"):
            link.configure((8, 1), (2, 1), 0, 0, 1.0)
        assert not link.ready
    finally:
        link.close()


def test_segments_have_no_name_to_find_and_are_freed_at_close():
    """Nothing goes into /dev/shm: the creator maps a sealed memory file, passes it to its attacher and keeps no
    descriptor of it; closed, it is unmapped; a closed link's endpoint leads nowhere (peer_gone)."""
    link = _created()
    name = link.name
    assert name not in _segments() and name in _mapped_by(os.getpid())
    p = _start("attach", link.endpoint, "2", "then=hold")
    try:
        _exchange(link, 2)
        _expect(p, "DONE")
        assert name in _mapped_by(p.pid) and link._seg.fd == -1  # passed: the creator closed its descriptor
    finally:
        p.kill()
        p.wait(GUARD_S)
        link.close()
    assert name not in _mapped_by(os.getpid())
    never = ShmPeerLink.create(capacity=8)
    assert never.name in _mapped_by(os.getpid())
    never.close()
    assert never.name not in _mapped_by(os.getpid())
    with pytest.raises(PeerFailure) as err:
        ShmPeerLink.attach(never.endpoint)
    assert err.value.code == "peer_gone"


def test_foreign_or_odd_segments_and_endpoints_are_refused_and_left_alone(tmp_path):
    for bad in (
        "shm://pdfe-../../etc/passwd",
        "shm:///dev/shm/x",
        "shm://pdfe-0123456789ABCDEF",
        "shm://pdfe-0123",
        "pdfe-0123456789abcdef",
    ):
        with pytest.raises(ValueError, match="expected shm://pdfe-<16 hex digits>"):
            ShmPeerLink.attach(bad)
    name = "pdfe-" + os.urandom(8).hex()
    path = Path("/dev/shm") / name
    try:
        path.write_bytes(b"NOTALINK" * 512)  # a file planted where the old links lived: never opened
        path.chmod(0o600)
        with pytest.raises(PeerFailure) as err:
            ShmPeerLink.attach("shm://" + name)
        assert err.value.code == "peer_gone"
        assert path.read_bytes() == b"NOTALINK" * 512  # untouched
    finally:
        path.unlink(missing_ok=True)


def _as_nobody(address: str, w: int) -> None:
    """A forked child of another user (nobody, 65534): connect to ``address``, report on pipe ``w`` that it is
    connected and then what it received (bytes, descriptors). Only system calls: safe after fork."""
    code = 1
    try:
        os.setgroups([])
        os.setgid(65534)
        os.setuid(65534)
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(address)
        os.write(w, b"CONNECTED\n")
        s.settimeout(GUARD_S)
        msg, fds, _, _ = socket.recv_fds(s, 1, 4)
        os.write(w, f"GOT {len(msg)} {len(fds)}\n".encode())
        code = 0
    finally:
        os._exit(code)


@pytest.mark.skipif(os.getuid() != 0, reason="a process of another user needs root to start")
def test_the_wake_up_socket_passes_the_segment_to_no_other_user():
    """A process of another user (nobody) connects to the creator's wake-up socket first: it is closed unanswered
    (no descriptor), and the creator keeps waiting for its attacher, which then gets the segment."""
    link = _created()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        _as_nobody("\0" + link.name, w)
    os.close(w)
    try:
        with os.fdopen(r) as said:
            assert said.readline().strip() == "CONNECTED"
            assert not link.accept_peer(0.0)  # accepted, seen to be another user's, closed
            assert said.readline().strip() == "GOT 0 0"
        assert os.waitpid(pid, 0)[1] == 0
        pid = 0
        assert link._seg.fd >= 0 and link._sock is None  # still the creator's alone
        _attached(link).close()
    finally:
        if pid:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        link.close()


def test_fences_exist_here():
    for backend in FENCES:
        name, rel, acq, full = make_fences(backend)
        rel(), acq(), full()
        assert name == backend


# -- the capability over the protocol ----------------------------------------------------------
def _serve(tmp_path, kind: str = "pd") -> tuple[subprocess.Popen, str]:
    path = tmp_path / f"{kind}-case.toml"
    path.write_text(case_to_toml(load_case("free_vibration", SHORT)))
    p = subprocess.Popen(
        [PDFE, "serve", kind, "--case", str(path)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    line = p.stdout.readline().strip()
    assert line.startswith("PDFE-SERVING "), line
    return p, line.split(" ", 1)[1]


def _ask(sock, frames):
    sock.send_multipart(frames)
    assert sock.poll(int(GUARD_S * 1000)), "no reply"
    return decode_header(sock.recv_multipart())[0]


def test_peer_shm_is_offered_and_its_requests_are_validated_before_anything_is_made(tmp_path):
    p, ep = _serve(tmp_path)
    s = zmq.Context.instance().socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(ep)
    decoy = Path("/dev/shm") / ("pdfe-" + os.urandom(8).hex())
    try:
        h = _ask(s, encode(m.HelloRequest(id=1, protocol_version=2, client="test")))
        tok, cap_max = h["session"], h["limits"]["shm_capacity_max"]
        assert "peer-shm" in h["capabilities"] and cap_max > 5
        bind = {"op": "peer_bind", "session": tok, "peer_public_key": ""}
        for req_id, extra in (
            (2, {"local": False, "shm_capacity": 64}),
            (3, {"local": True, "shm_capacity": cap_max + 1}),
            (4, {"local": True, "shm_capacity": 4}),
            (5, {"local": True, "shm_capacity": 1 << 40}),
            (6, {"local": True, "shm_capacity": "64"}),
        ):
            h = _ask(s, [msgpack.packb({**bind, "id": req_id, **extra})])
            assert h["ok"] is False and h["code"] == "schema" and h["id"] == req_id, h
        assert _mapped_by(p.pid) == set()  # nothing made by a refused request
        decoy.write_bytes(b"\0" * 4096)
        decoy.chmod(0o600)
        conn = {"op": "peer_connect", "session": tok, "public_key": ""}
        for req_id, endpoint, code in (
            (7, "shm://pdfe-../x", "schema"),
            (8, "shm://" + decoy.name + "0", "schema"),
            (9, "shm://pdfe-0123456789abcdef", "peer_gone"),
            (10, "shm://" + decoy.name, "peer_gone"),  # a planted file is no link: nothing listens there
        ):
            h = _ask(s, [msgpack.packb({**conn, "id": req_id, "endpoint": endpoint})])
            assert h["ok"] is False and h["code"] == code and h["id"] == req_id, (endpoint, h)
        h = _ask(s, [msgpack.packb({**conn, "id": 11, "endpoint": "shm://" + decoy.name, "public_key": "x" * 40})])
        assert h["code"] == "schema"
        assert decoy.read_bytes() == b"\0" * 4096  # attached to nothing, unlinked nothing
        h = _ask(s, encode(m.PeerBindRequest(id=12, session=tok, local=True, peer_public_key="", shm_capacity=64)))
        assert h["ok"] and ENDPOINT_RE.match(h["endpoint"]) and h["public_key"] == "", h
        made = ENDPOINT_RE.match(h["endpoint"]).group(1)
        assert _mapped_by(p.pid) == {made} and made not in _segments() and decoy.name in _segments()
        # before peer_setup a new peer_bind replaces the link (the manager's fallback): the first segment is gone
        h = _ask(s, encode(m.PeerBindRequest(id=13, session=tok, local=True, peer_public_key="", shm_capacity=64)))
        assert h["ok"] and ENDPOINT_RE.match(h["endpoint"]), h
        again = ENDPOINT_RE.match(h["endpoint"]).group(1)
        assert again != made and _mapped_by(p.pid) == {again}
    finally:
        s.close(0)
        p.terminate()
        p.wait(GUARD_S)
        decoy.unlink(missing_ok=True)


def test_coupled_run_over_shared_memory_equals_ipc_tcp_and_in_process_bit_for_bit():
    """Interface at 0.9 m: the released end's wave crosses it at 0.28 ms, 2400 steps couple both ways."""
    case = load_case(
        "free_vibration",
        [
            "coupling.x_interface=0.9",
            "time.t_end=3.6e-4",
            "time.snapshot_times=[1.8e-4, 3.6e-4]",
            "metrics.tip_windows=[]",
        ],
    )
    r = {link: run(case, "schwarz", transport={"peer_link": link}) for link in ("auto", "ipc", "tcp")}
    r["in"] = run(case, "schwarz", transport={"solvers": "inproc"})
    assert [r[k].metrics["peer_link"] for k in ("auto", "ipc", "tcp", "in")] == ["shm", "ipc", "tcp", "inproc"]
    for key in ("tip_u", "snap_fe", "snap_pd", "energy", "energy_kinetic", "energy_strain"):
        assert (
            r["auto"][key].tobytes() == r["in"][key].tobytes() == r["ipc"][key].tobytes() == r["tcp"][key].tobytes()
        ), key
    assert not _mapped_by(os.getpid())  # the manager holds no segment of theirs


def test_a_forced_link_that_cannot_be_had_is_refused_before_anything_runs(tmp_path):
    from pdfe.coupling_manager.schwarz import CouplingError

    case = load_case("free_vibration", SHORT)
    p, ep = _serve(tmp_path, "pd")  # started by hand: not launched by this run, so not known to share the host
    try:
        with pytest.raises(CouplingError, match=re.escape("peer_link 'shm' needs both solvers launched on this host")):
            run(case, "schwarz", pd=ep, transport={"peer_link": "shm"})
    finally:
        p.terminate()
        p.wait(GUARD_S)
    with pytest.raises(ValueError, match="peer_link 'udp' is not valid"):
        run(case, "schwarz", transport={"peer_link": "udp"})


def test_sigterm_ends_a_solver_waiting_for_its_shared_memory_peer_and_removes_its_segment(tmp_path):
    """peer_bind over shm, peer_setup with the longest timeout, run with no peer ever attaching:
    the solver waits, SIGTERM ends it (143) and its segment name is gone."""
    import signal as sig

    p, ep = _serve(tmp_path)
    s = zmq.Context.instance().socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(ep)
    name = None
    try:
        h = _ask(s, encode(m.HelloRequest(id=1, protocol_version=2, client="test")))
        tok, n_in = h["session"], len(h["info"]["layers"]["gamma1"]["nodes"])
        h = _ask(s, encode(m.PeerBindRequest(id=2, session=tok, local=True, peer_public_key="", shm_capacity=64)))
        name = ENDPOINT_RE.match(h["endpoint"]).group(1)
        assert name in _mapped_by(p.pid)
        h = _ask(
            s,
            encode(
                m.PeerSetupRequest(
                    id=3,
                    session=tok,
                    send_layer="to_fe",
                    recv_layer="gamma1",
                    peer_shape=[2, 1],
                    peer_probes=0,
                    peer_timeout_s=600.0,
                ),
                {"weights": np.zeros((n_in, 2))},
            ),
        )
        assert h["ok"], h
        s.send_multipart(encode(m.RunRequest(id=4, session=tok, step=1, n_steps=10)))
        assert not s.poll(300)  # waiting for a peer that never attaches
        p.send_signal(sig.SIGTERM)
        assert p.wait(GUARD_S) == 143
    finally:
        s.close(0)
        if p.poll() is None:
            p.kill()
            p.wait(GUARD_S)
    assert name is not None and name not in _segments() and not _mapped_by(p.pid)


def test_sigterm_ends_a_solver_blocked_on_a_silent_attached_peer(tmp_path):
    """FE attached to PD's segment runs alone: it blocks for PD's frame, SIGTERM ends it (143)."""
    import signal as sig

    pp, pep = _serve(tmp_path, "pd")
    fp, fep = _serve(tmp_path, "fe")
    socks = []
    try:
        for ep in (pep, fep):
            s = zmq.Context.instance().socket(zmq.DEALER)
            s.setsockopt(zmq.LINGER, 0)
            s.connect(ep)
            socks.append(s)
        hp = _ask(socks[0], encode(m.HelloRequest(id=1, protocol_version=2, client="test")))
        hf = _ask(socks[1], encode(m.HelloRequest(id=1, protocol_version=2, client="test")))
        h = _ask(
            socks[0],
            encode(m.PeerBindRequest(id=2, session=hp["session"], local=True, peer_public_key="", shm_capacity=64)),
        )
        h = _ask(
            socks[1], encode(m.PeerConnectRequest(id=2, session=hf["session"], endpoint=h["endpoint"], public_key=""))
        )
        assert h["ok"], h
        n_in = len(hf["info"]["layers"]["gamma2"]["nodes"])
        n_peer = len(hp["info"]["layers"]["to_fe"]["nodes"])
        h = _ask(
            socks[1],
            encode(
                m.PeerSetupRequest(
                    id=3,
                    session=hf["session"],
                    send_layer="to_pd",
                    recv_layer="gamma2",
                    peer_shape=[n_peer, 1],
                    peer_probes=hp["info"]["n_probes"],
                    peer_timeout_s=600.0,
                ),
                {"weights": np.zeros((n_in, n_peer))},
            ),
        )
        assert h["ok"], h
        socks[1].send_multipart(encode(m.RunRequest(id=4, session=hf["session"], step=1, n_steps=10)))
        assert not socks[1].poll(300)  # blocked on PD's first frame
        fp.send_signal(sig.SIGTERM)
        assert fp.wait(GUARD_S) == 143
    finally:
        for s in socks:
            s.close(0)
        for p in (pp, fp):
            p.terminate()
            p.wait(GUARD_S)


class _FixedRoom:
    """A CpuRoom whose verdict is set by the test (the real one reads /proc/loadavg)."""

    def __init__(self, crowded: bool):
        self.crowded, self.samples, self.crowded_samples = crowded, 0, 0

    def sample(self, peer_awake: bool = True) -> bool:
        self.samples += 1
        return self.crowded

    def close(self) -> None:
        pass


@pytest.mark.parametrize("crowded,grown", [(False, False), (True, False), (False, True)])
def test_the_reader_spins_only_while_each_solver_has_a_cpu(crowded, grown):
    """A reader thread waits for frames the main thread publishes later: with room it spins and
    catches every frame without sleeping (the budget, 60 s, outlasts any delay here); on a crowded
    machine it never spins, it sleeps at once and the writer wakes it. Each frame is published
    only once the reader is seen waiting (spinning: its wait counter moved; sleeping: its
    ``sleeping`` word is set), so every receive takes the path under test. ``grown``: a budget of
    1 us that has grown to twice the usual wait (set to 1000 s: capped at 60 s) spins as well."""
    a = ShmPeerLink.create(capacity=8 + 4 + PROBES, room=_FixedRoom(False))
    spin = {"spin_max_s": 1e-6, "spin_grow_s": 60.0} if grown else {"spin_max_s": 60.0}
    b = _attached(a, room=_FixedRoom(crowded), **spin)
    if grown:
        b._wait_ema_ns = 1e12  # the moving average of the waits: 1000 s
    try:
        for link in (a, b):
            link.configure((8, 1), (8, 1), PROBES, PROBES, GUARD_S)
        steps, got, errors = 20, [], []

        def reader():
            try:
                for s in range(1, steps + 1):
                    got.append(b.recv(s).copy())
            except Exception as err:  # noqa: BLE001 - reported by the main thread
                errors.append(err)

        t = threading.Thread(target=reader)
        t.start()
        sleeping_word = b._in + shm_link._SLEEP  # the reader's 'sleeping' control line
        for s in range(1, steps + 1):
            while not errors and (b._w[sleeping_word] != s if crowded else b._waits < s):
                pass  # wait for the reader to be waiting for frame s (an event, not a clock)
            a.send(s, values(1, s, 8), row(1, s, PROBES))
        t.join(GUARD_S)
        assert not errors and len(got) == steps
        assert all(g.tobytes() == values(1, s, 8).tobytes() for s, g in enumerate(got, 1))
        st = b.stats
        if crowded:
            assert st["spin_ok"] == st["spin_fail"] == 0 and st["sleeps"] >= steps and st["crowded_waits"] == steps
            assert a.stats["wakeups_sent"] == steps
        else:
            assert st["spin_ok"] == steps and st["sleeps"] == 0 and st["crowded_waits"] == 0
            assert a.stats["wakeups_sent"] == 0
    finally:
        a.close()
        b.close()
