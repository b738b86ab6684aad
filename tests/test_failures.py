"""A solver process that dies or hangs ends the coupled run within seconds, named, with results kept."""

import os
import signal
import threading
import time

import numpy as np
import pytest

from pdfe.cases import load_case
from pdfe.coupling_manager.results import read_metrics, read_result
from pdfe.coupling_manager.runner import RunFailed, RunOptions, run_case


def _solver_pid(kind: str, timeout: float = 30.0) -> int:
    """PID of the `pdfe serve KIND` process launched by this test process."""
    me = str(os.getpid()).encode()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if b"serve" in cmd and kind.encode() in cmd and b"--parent-pid" in cmd and cmd[cmd.index(b"--parent-pid") + 1] == me:
                return int(pid)
        time.sleep(0.05)
    raise AssertionError(f"no {kind} solver process found")


def _sabotage(kind: str, sig: int, after_s: float, done: dict) -> threading.Thread:
    def act():
        pid = _solver_pid(kind)
        time.sleep(after_s)
        done["t"] = time.monotonic()
        os.kill(pid, sig)
        done["pid"] = pid

    th = threading.Thread(target=act, daemon=True)
    th.start()
    return th


def _alive(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().split()[2]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize(
    "sig,what,mode,limit",
    [  # measured 0.05 s (liveness check every 0.1 s), 3.0 s (peer timeout), 2.1 s (2 s + 100 step times)
        (signal.SIGKILL, "exited", None, 1.0),
        (signal.SIGSTOP, "stopped answering", None, 4.5),
        (signal.SIGSTOP, "no reply", "relay", 4.5),
    ],
)
def test_dead_or_hung_pd_solver_ends_the_run_quickly(tmp_path, sig, what, mode, limit):
    case = load_case("free_vibration", ["time.t_end=25e-3", "time.snapshot_times=[1.5e-4]", "metrics.tip_windows=[]"])
    done: dict = {}
    th = _sabotage("pd", sig, 2.0, done)
    with pytest.raises(RunFailed) as err:
        extra = {"schwarz_mode": mode} if mode else {}
        run_case(case, "schwarz", tmp_path / "r", RunOptions(quiet=True, extra=extra))
    noticed = time.monotonic() - done["t"]
    th.join()
    msg = str(err.value)
    assert "'pd'" in msg and "time step" in msg and "iteration" in msg and what in msg, msg
    print(f"{what}: noticed after {noticed:.2f} s")
    assert noticed < limit, noticed
    m = read_metrics(tmp_path / "r")
    assert m["status"] == "failed" and "'pd'" in m["error"]
    r = read_result(tmp_path / "r")
    assert 0 < r["t"][-1] < 25e-3  # everything up to the last committed step is kept
    assert np.all(np.isfinite(r["tip_u"]))
    assert r["snap_pd"].shape[0] == 1
    time.sleep(0.5)
    assert not _alive(done["pid"])  # launched processes never outlive the manager
    assert not _alive(_pid_or_none("fe"))


def _pid_or_none(kind):
    try:
        return _solver_pid(kind, timeout=0.2)
    except AssertionError:
        return -1
