"""The shared-memory path against another local user and a hostile peer: nobody can bind a link's wake-up socket
before its creator, a full backlog does not hang the attacher, a run whose shared-memory set-up fails falls back
to the socket path (the other user simulated in this process: the orderings that prevent the attacks are what is
tested), and a peer that would truncate the segment under the other's mapping (SIGBUS) cannot: the segment is
sealed, and an attacher refuses one that is not before mapping it (real processes)."""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

import pytest

from pdfe.protocols.transport import shm_link
from pdfe.protocols.transport.peer import PeerFailure
from pdfe.protocols.transport.shm_link import ShmPeerLink, shm_available

pytestmark = pytest.mark.skipif(not shm_available(), reason="needs Linux with sealed memory files and a memory fence")


def test_the_wake_up_socket_is_bound_before_the_segment_name_is_visible(monkeypatch):
    """A squatter that learns the name the moment the segment exists (/proc/net/unix lists it from the bind on)
    tries to bind the socket's name: too late."""
    tried = []
    real = shm_link._Segment

    def watched(name, create, size=0):
        seg = real(name, create, size)
        if create:  # the segment exists from here on: squat its socket
            squat = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                squat.bind("\0" + name)
                tried.append("bound")
            except OSError as err:
                tried.append(errno.errorcode[err.errno])
            finally:
                squat.close()
        return seg

    monkeypatch.setattr(shm_link, "_Segment", watched)
    link = ShmPeerLink.create(capacity=16)
    try:
        assert tried == ["EADDRINUSE"]
    finally:
        link.close()


def test_a_name_taken_beforehand_is_skipped(monkeypatch):
    """A socket name bound by someone else (a squatter that guessed it) makes the creator take another name,
    creating nothing under the taken one."""
    taken, fresh = "0123456789abcdef", "fedcba9876543210"
    squat = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    squat.bind("\0pdfe-" + taken)
    names = iter([taken, fresh])
    monkeypatch.setattr(shm_link.secrets, "token_hex", lambda n: next(names))
    try:
        link = ShmPeerLink.create(capacity=16)
        try:
            assert link.endpoint == "shm://pdfe-" + fresh
            assert not os.path.exists("/dev/shm/pdfe-" + taken)
        finally:
            link.close()
    finally:
        squat.close()


def test_a_full_backlog_gives_peer_timeout_not_a_hang():
    """Strangers fill the creator's listen backlog (nobody accepts): the attacher's connect gives up at its
    deadline with peer_timeout instead of blocking without one."""
    link = ShmPeerLink.create(capacity=16)
    fillers = []
    try:
        while True:  # connect until the kernel refuses: the backlog is full
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.setblocking(False)
            try:
                s.connect("\0" + link.name)
            except BlockingIOError:
                s.close()
                break
            fillers.append(s)
            assert len(fillers) < 10_000
        with pytest.raises(PeerFailure) as err:
            ShmPeerLink.attach(link.endpoint, connect_timeout_s=0.2)
        assert err.value.code == "peer_timeout" and "backlog is full" in str(err.value)
    finally:
        for s in fillers:
            s.close()
        link.close()


@pytest.mark.parametrize(
    "who,mode,links",
    [
        ("pd", "peer", {"peer_link": "ipc"}),  # the binder cannot create a segment: peer_bind is unsupported
        ("fe", "peer", {"peer_link": "ipc"}),  # the attacher cannot connect: peer_timeout from peer_connect
        ("pd", "relay", {"relay_link": "fe:shm,pd:zmq"}),  # no control channel for PD: its requests stay on ZeroMQ
    ],
)
def test_a_run_whose_shared_memory_set_up_fails_falls_back_to_the_socket_path(faulty, small_case, who, mode, links):
    from pdfe.coupling_manager.api import run

    faulty(f"{who}:noshm@0")
    case = small_case(1, "time.t_end=1e-4", "time.snapshot_times=[1e-4]")  # 667 steps: the set-up is what counts
    r = run(case, "schwarz", transport={"mode": mode}, **{who: "faulty"})
    assert r.metrics["status"] == "ok"
    for k, v in links.items():
        assert r.metrics[k] == v, r.metrics
    if mode == "peer":
        assert "the shared-memory link could not be set up" in r.log and "the direct path uses ipc" in r.log


# -- a peer that would truncate the segment (issue 27: SIGBUS) ------------------------------------------------
HERE = Path(__file__).resolve().parent


def _peer_script(script: str, *args: str):
    from test_shm_link import _start

    if script == "shm_peer.py":
        return _start(*args)
    import queue
    import subprocess
    import sys
    import threading

    p = subprocess.Popen(
        [sys.executable, str(HERE / script), *args], stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True
    )
    p.lines = queue.Queue()
    threading.Thread(target=lambda: [p.lines.put(x.strip()) for x in p.stdout], daemon=True).start()
    return p


@pytest.mark.parametrize("hostile", ["attacher", "creator"])
def test_a_peer_that_truncates_the_segment_is_refused_and_the_other_side_keeps_running(hostile):
    """The hostile side keeps a descriptor of the segment and, after step 5 of 40, tries to shrink it to 0 B, to
    grow it and to shrink it through /proc/self/fd: every try fails with EPERM (the seals are the inode's), and
    this side, which would die of SIGBUS at its next access to a truncated mapping, exchanges all 40 steps."""
    from test_shm_link import GUARD_S, PROBES, _created, _exchange, _expect

    if hostile == "attacher":
        link = _created()
        p = _peer_script("shm_peer.py", "attach", link.endpoint, "40", "truncate=5", "then=exit")
    else:
        p = _peer_script("shm_peer.py", "create", "-", "40", "truncate=5", "seed_out=1", "seed_in=2", "then=exit")
        link = ShmPeerLink.attach(_expect(p, "ENDPOINT")[1], connect_timeout_s=GUARD_S)
        link.configure((8, 1), (8, 1), PROBES, PROBES, 30.0)
    try:
        if hostile == "attacher":
            got = _exchange(link, 40)
        else:  # this side is the script's attacher: it sends seed 2 and expects seed 1
            from shm_peer import row, values

            got = []
            for s in range(1, 41):
                link.send(s, values(2, s, 8), row(2, s, PROBES))
                got.append(link.recv(s).copy())
                assert got[-1].tobytes() == values(1, s, 8).tobytes()
        assert _expect(p, "TRUNCATE")[1:] == ["EPERM", "EPERM", "EPERM"]
        assert _expect(p, "DONE")[1] == "40" and len(got) == 40
    finally:
        link.close()
        p.wait(GUARD_S)
    assert p.returncode == 0


@pytest.mark.parametrize(
    "kind,code,words,truncated",
    [
        ("unsealed", "peer_error", "is not sealed against resizing (seals 0x0", "done"),
        ("nosealing", "peer_error", "is not sealed against resizing (seals 0x1", "done"),
        ("shrink", "peer_error", "is not sealed against resizing (seals 0x3", "EPERM"),
        ("write", "peer_error", "is sealed against writing", "EPERM"),
        ("file", "peer_error", "not a sealable memory file", "done"),
        ("pipe", "peer_error", "not a memory file of this user", "-"),
        ("none", "peer_error", "passed 0 descriptors", "-"),
        ("two", "peer_error", "passed 2 descriptors", "EPERM"),
        ("close", "peer_gone", "closed without passing a segment", "-"),
    ],
)
def test_a_segment_a_peer_could_resize_is_refused_by_name_before_it_is_mapped(kind, code, words, truncated):
    """A hostile creator (a real process) passes an unsealed or otherwise wrong descriptor and then truncates
    what it passed to 0 B: the attach refuses it naming why, before mapping anything (a mapping of it would be
    SIGBUS for this test process), and leaves no descriptor open."""
    from test_shm_link import GUARD_S, _expect

    p = _peer_script("shm_hostile_creator.py", kind)
    fds_before = set(os.listdir("/proc/self/fd"))
    try:
        endpoint = _expect(p, "ENDPOINT")[1]
        with pytest.raises(PeerFailure) as err:
            ShmPeerLink.attach(endpoint, connect_timeout_s=GUARD_S)
        assert err.value.code == code and words in str(err.value), str(err.value)
        assert _expect(p, "SENT")[1] == truncated
        assert set(os.listdir("/proc/self/fd")) <= fds_before  # what came was closed, nothing mapped
    finally:
        p.stdin.close()
        p.wait(GUARD_S)


@pytest.mark.parametrize("mode,links", [("peer", {"peer_link": "ipc"}), ("relay", {"relay_link": "fe:shm,pd:zmq"})])
def test_a_solver_offering_an_unsealed_segment_is_refused_and_the_run_falls_back_to_the_socket(
    faulty, small_case, mode, links
):
    """PD creates its peer link's and its control channel's segments unsealed: FE's peer_connect and the
    manager's attach refuse them (peer_error naming the seals), and the run completes over the socket path."""
    from pdfe.coupling_manager.api import run

    faulty("pd:unsealed@0")
    case = small_case(1, "time.t_end=1e-4", "time.snapshot_times=[1e-4]")
    r = run(case, "schwarz", transport={"mode": mode}, pd="faulty")
    assert r.metrics["status"] == "ok"
    for k, v in links.items():
        assert r.metrics[k] == v, r.metrics
    if mode == "peer":
        assert "the shared-memory link could not be set up" in r.log and "not sealed against resizing" in r.log


@pytest.mark.parametrize("mode,link", [("peer", ("peer_link", "shm")), ("relay", ("relay_link", "shm"))])
def test_a_solver_that_truncates_its_segments_mid_run_gets_eperm_and_the_run_is_unchanged(
    faulty, small_case, tmp_path, monkeypatch, mode, link
):
    """PD keeps a descriptor of each segment it makes (its peer link's, its control channel's) and at step 50
    tries to shrink each to 0 B: every try fails with EPERM, the other processes (FE, the manager), which would
    have died of SIGBUS, carry on, and the run is bitwise the one without the attack."""
    from pdfe.coupling_manager.api import run

    out = tmp_path / "truncations.txt"
    monkeypatch.setenv("PDFE_FAULT_LOG", str(out))
    faulty("pd:truncate@50")
    case = small_case(1, "time.t_end=1e-4", "time.snapshot_times=[1e-4]")
    attacked = run(case, "schwarz", transport={"mode": mode}, pd="faulty")
    plain = run(case, "schwarz", transport={"mode": mode})
    assert attacked.metrics["status"] == "ok" and attacked.metrics[link[0]] == link[1], attacked.metrics
    assert out.read_text().split() == ["EPERM"], out.read_text()  # one segment a run, refused
    for name, want in plain.arrays.items():
        assert attacked.arrays[name].tobytes() == want.tobytes(), name
