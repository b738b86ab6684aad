"""A solver that dies, freezes, hangs or fails at step k (a fault kind, driven by that event, never by
a sleep): the run ends named, with every step both solvers committed on disk, and can be resumed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdfe.cases import load_case
from pdfe.coupling_manager.api import RunFailed, run
from pdfe.coupling_manager.results import read_result

#: 16,000 steps; a snapshot before any restart point and one at the end (after it)
CASE = ["time.t_end=2.4e-3", "time.snapshot_times=[1.5e-4, 2.4e-3]", "metrics.tip_windows=[]"]


@pytest.fixture(scope="module")
def whole_bar(tmp_path_factory):
    """The uninterrupted run of CASE (solver processes, no restart files): what every resumed bar run must equal."""
    return run(load_case("free_vibration", CASE), "schwarz", out=tmp_path_factory.mktemp("whole") / "r")


def _children() -> list[int]:
    me, out = str(os.getpid()).encode(), []
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
                state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if b"--parent-pid" in cmd and cmd[cmd.index(b"--parent-pid") + 1] == me and state != "Z":
                out.append(int(pid))
    return out


def _failed_run(tmp_path, who: str, action: str, step: int, mode: str = "auto", **transport):
    case = load_case("free_vibration", CASE)
    with pytest.raises(RunFailed) as err:
        run(case, "schwarz", out=tmp_path / "r", transport={"mode": mode, **transport}, **{who: "faulty"})
    r = read_result(tmp_path / "r")
    m = r.metrics
    assert m["status"] == "failed" and m["solvers"][who]["status"] == "failed"
    assert r["t"].size == m["last_committed_step"] + 1  # every step both committed, and only those
    assert np.all(np.isfinite(r["tip_u"])) and np.all(np.isfinite(r["energy"]))
    np.testing.assert_array_equal(r["t"], np.arange(r["t"].size) * case.time.dt)
    assert not _children()  # launched processes never outlive the run
    return str(err.value), m, r


@pytest.mark.parametrize(
    "who,step,mode,relay_link",
    [
        ("pd", 300, "auto", "auto"),  # killed late on this path, by either solver: the peer-link test (step 5000)
        ("pd", 300, "relay", "shm"),
        ("fe", 700, "relay", "shm"),
        ("pd", 300, "relay", "zmq"),
    ],
)
def test_a_killed_solver_ends_the_run_with_everything_committed_kept(tmp_path, faulty, who, step, mode, relay_link):
    faulty(f"{who}:die@{step}")
    if mode == "relay":  # the relayed path is slower per step: fault earlier, run shorter
        step = min(step, 700)
    msg, m, r = _failed_run(tmp_path, who, "die", step, mode, relay_link=relay_link)
    assert m["relay_link"] == (None if mode == "auto" else relay_link)
    # killed while committing `step`: it committed step - 1 (its last frame may still have been in ZeroMQ's queue)
    assert m["last_committed_step"] in (step - 1, step - 2)
    assert (
        f"solver '{who}' at time step {m['last_committed_step'] + 1}, "
        f"iteration 1 during '{'run' if mode == 'auto' else 'advance'}'" in msg
    )
    assert "killed by SIGKILL" in msg and str(tmp_path / "r") in msg


@pytest.mark.parametrize(
    "action,mode,words",
    [
        ("error", "auto", ["[solver_error] RuntimeError: injected fault at step 3000"]),
        ("error", "relay", ["[solver_error] RuntimeError: injected fault at step 300"]),
        ("stop", "auto", ["stopped"]),
        ("hang", "auto", ["stopped answering (hung?)", "peer_timeout"]),
        ("hang", "relay", ["no reply within", "(hung?)"]),
    ],
)
def test_a_failing_frozen_or_hung_solver_is_named(tmp_path, faulty, action, mode, words):
    step = 3000 if mode == "auto" else 300
    faulty(f"pd:{action}@{step}")
    msg, m, _ = _failed_run(tmp_path, "pd", action, step, mode)
    assert m["relay_link"] == (
        "shm" if mode == "relay" else None
    )  # 'auto': the relayed requests went through the control channel
    committed = m["last_committed_step"]
    assert committed == step - 1 if action == "error" else committed in (step - 1, step - 2)
    assert f"solver 'pd' at time step {committed + 1}" in msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("link", ["shm", "ipc"])
@pytest.mark.parametrize("who", ["fe", "pd"])
def test_a_killed_solver_is_named_over_each_local_peer_link(tmp_path, faulty, link, who):
    """Over shared memory the survivor learns of the death from its closed wake-up socket
    (peer_gone), over ipc from its peer timeout; either way the dead solver is named. Step 5000 is
    a late kill (chunks after the first) and shm is the link 'auto' picks: this is also the late kill
    of either solver on the direct path.

    What is kept is the dead solver's record as far as its frames reached the survivor (each
    carries its last committed row): a frame in shared memory is there once written, so the
    record ends at 4999 or 4998; over ipc its last two frames may still sit in the dead
    process's ZeroMQ queue when it is killed (seen under load), and the survivor, which needed
    frame 4999 to send the frame the dead solver used at step 5000, holds rows to 4997 at least."""
    faulty(f"{who}:die@5000")
    msg, m, _ = _failed_run(tmp_path, who, "die", 5000, peer_link=link)
    kept = (4999, 4998) if link == "shm" else (4999, 4998, 4997)
    assert m["peer_link"] == link and m["relay_link"] is None and m["last_committed_step"] in kept
    assert (
        f"solver '{who}' at time step {m['last_committed_step'] + 1}, iteration 1 during 'run'" in msg
        and "killed by SIGKILL" in msg
        and str(tmp_path / "r") in msg
    )


@pytest.mark.parametrize("dim,die,every", [pytest.param(1, 9000, 4000, id="bar"), pytest.param(2, 90, 40, id="plate")])
def test_resume_after_a_kill_equals_the_uninterrupted_run_bit_for_bit(
    tmp_path, faulty, small_case, request, dim, die, every
):
    """A solver killed at step ``die``: the run resumed from its last restart file (every ``every`` steps)
    ends with the uninterrupted run's arrays, bit for bit (bar: 16,000 steps; plate: the small plate's 120)."""
    case = load_case("free_vibration", CASE) if dim == 1 else small_case(dim)
    faulty(f"pd:die@{die}")
    with pytest.raises(RunFailed, match="continue with: pdfe run --resume"):
        run(case, "schwarz", out=tmp_path / "r", pd="faulty", checkpoint_every=every)
    resumed = run(case, "schwarz", out=tmp_path / "r", overwrite=True, resume=tmp_path / "r")
    assert resumed.metrics["resumed_from_step"] == die // every * every
    whole = request.getfixturevalue("whole_bar") if dim == 1 else run(case, "schwarz", out=tmp_path / "whole")
    for k in whole.keys():
        np.testing.assert_array_equal(resumed[k], whole[k], err_msg=k)


def _pdfe(*args, env=None, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [str(Path(sys.executable).parent / "pdfe"), *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_manager_writes_everything_stops_its_solvers_and_resumes_bitwise(tmp_path, whole_bar, sig, code):
    """The signal is sent once the run has written its first checkpoint (an event, not a delay), at step
    2000 of 16,000; the run resumed by the command line equals the uninterrupted run bit for bit."""
    out, tmp = tmp_path / "r", tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    args = ["run", "free_vibration", "--method", "schwarz", "--out", str(out), "--quiet", "--checkpoint-every", "2000"]
    p = _pdfe(*args, *sum((["--set", s] for s in CASE), []), env=env)
    for _ in range(600):  # poll for the event: the first restart file (at most 60 s)
        if (out / "checkpoint.npz").is_file() or p.poll() is not None:
            break
        try:
            p.wait(0.1)
        except subprocess.TimeoutExpired:
            pass
    assert p.poll() is None, p.communicate()
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "Traceback" not in err and "interrupted by" in err and "--resume" in err
    r = read_result(out)
    assert r.metrics["status"] == "interrupted" and r["t"].size == r.metrics["last_committed_step"] + 1
    assert r.metrics["checkpoints_written"] >= 1
    assert list(tmp.iterdir()) == []  # the run's private directory is gone
    left = [pid for pid in os.listdir("/proc") if pid.isdigit() and str(out) in _cmdline(pid)]
    assert not left
    q = _pdfe("run", "--resume", str(out), "--quiet", env=env)
    _, err = q.communicate(timeout=120)
    assert q.returncode == 0, err
    a = read_result(out)
    assert a.metrics["status"] == "ok" and a.metrics["resumed_from_step"] > 0
    assert sorted(a.keys()) == sorted(whole_bar.keys())
    for k in whole_bar.keys():
        np.testing.assert_array_equal(a[k], whole_bar[k], err_msg=k)


def _cmdline(pid: str) -> str:
    try:
        return open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""
