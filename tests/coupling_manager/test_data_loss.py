"""Nothing computed is lost and nothing not pdfe's is deleted: a SIGKILLed manager's directory resumes, a second
SIGINT is handled like the first, a failed resume keeps the restart file it resumed from, ``--overwrite`` removes
only pdfe's own files, a dangling-symlink or over-long ``--out`` is refused before the run, a killed solver's ipc
directory is removed. Faults are events (a solver that fails at step k, the first restart file on disk)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from pdfe.cases import load_case
from pdfe.cli import EXIT_BAD_INPUT, main
from pdfe.coupling_manager.api import RunFailed, run
from pdfe.coupling_manager.results import read_result
from pdfe.protocols.transport.security import RUN_DIR_PREFIX, SOLVER_DIR_PREFIX, process_dir

#: the small bar of tests/conftest.py: 2667 steps
SMALL = [
    "fe.dx=1e-3",
    "pd.dx=1e-3",
    "coupling.x_interface=0.9",
    "time.t_end=4e-4",
    "time.snapshot_times=[3e-4, 4e-4]",
    "metrics.tip_windows=[]",
]
SETS = sum((["--set", s] for s in SMALL), [])


@pytest.fixture
def faulty(faulty, monkeypatch, tmp_path):
    """The fault kind (tests/conftest.py's ``faulty``) with a private temp dir for this process and its solvers."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", None)
    return faulty


def _pdfe(*args: str, env: dict) -> subprocess.Popen:
    exe = str(Path(sys.executable).parent / "pdfe")
    return subprocess.Popen([exe, *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(p: subprocess.Popen, path: Path) -> None:
    """Poll for the event ``path`` exists (at most 60 s); the process must still run."""
    for _ in range(600):
        if path.is_file() or p.poll() is not None:
            break
        try:
            p.wait(0.1)
        except subprocess.TimeoutExpired:
            pass
    assert p.poll() is None, p.communicate()


def _kill_solvers_of(manager_pid: int) -> None:
    """SIGKILL the solver processes launched by ``manager_pid`` (their ``--parent-pid``), stopped ones too."""
    me = str(manager_pid).encode()
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if b"--parent-pid" in cmd and cmd[cmd.index(b"--parent-pid") + 1] == me:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except ProcessLookupError:
                    pass


def test_a_sigkilled_manager_leaves_a_directory_that_resumes(tmp_path, faulty):
    """The manager killed (SIGKILL: no handler runs) once its first restart file is on disk, while its PD
    solver is frozen at step 1500 (so the run cannot end first): the directory holds case.toml and a marked
    metrics.json (status running) beside checkpoint.npz, and ``pdfe run --resume DIR`` finishes the run."""
    faulty("pd:stop@1500")
    out = tmp_path / "r"
    args = ["run", "free_vibration", "--out", str(out), "--pd-kind", "faulty", "--checkpoint-every", "1000"]
    p = _pdfe(*args, "--quiet", *SETS, env=dict(os.environ))
    _wait_for(p, out / "checkpoint.npz")
    p.kill()
    p.communicate(timeout=60)
    _kill_solvers_of(p.pid)  # the frozen PD solver cannot notice its manager's death: the test ends it
    assert {"case.toml", "metrics.json", "checkpoint.npz"} <= {q.name for q in out.iterdir()}
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "running" and m["result_format"] == 1 and m["method"] == "schwarz"
    env = {k: v for k, v in os.environ.items() if k != "PDFE_FAULT"}
    q = _pdfe("run", "--resume", str(out), "--quiet", env=env)
    _, err = q.communicate(timeout=120)
    assert q.returncode == 0, err
    r = read_result(out)
    assert r.metrics["status"] == "ok" and r.metrics["resumed_from_step"] == 1000 and r["t"].size == 2668


def test_a_second_sigint_is_handled_like_the_first(tmp_path):
    """Two SIGINTs back to back once the first restart file is written (step 2000 of 16,000): exit 130, no
    traceback, the results and the restart file written, the run resumable."""
    out = tmp_path / "r"
    case = ["time.t_end=2.4e-3", "time.snapshot_times=[1.5e-4, 2.4e-3]", "metrics.tip_windows=[]"]
    args = ["run", "free_vibration", "--out", str(out), "--quiet", "--checkpoint-every", "2000"]
    p = _pdfe(*args, *sum((["--set", s] for s in case), []), env=dict(os.environ))
    _wait_for(p, out / "checkpoint.npz")
    p.send_signal(signal.SIGINT)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "Traceback" not in err and "--resume" in err, err
    r = read_result(out)
    assert r.metrics["status"] == "interrupted" and r["t"].size == r.metrics["last_committed_step"] + 1
    assert "checkpoint.npz" in r.metrics["files"]


def test_a_repeated_signal_only_asks_again_to_stop():
    """Two signals delivered one after the other (each handled before the next is sent; back to back, as
    above, the kernel may merge them): the second raises nothing, the run is asked to stop once."""
    from pdfe.coupling_manager.api import stop_on_signals
    from pdfe.coupling_manager.recording import RunControl

    control = RunControl()
    with stop_on_signals(control):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
    assert control.stop_signal == signal.SIGINT


def test_a_resume_that_fails_before_its_first_checkpoint_keeps_the_one_it_resumed_from(tmp_path, faulty):
    """Killed at step 2200 (restart files every 1000 steps: the last at 2000); resumed, killed again at 2100,
    before the resumed run's own first restart file: the one of step 2000 is still there, and listed, and a
    third run resumes from it to the end, equal to the uninterrupted run bit for bit."""
    case = load_case("free_vibration", SMALL)
    out = tmp_path / "r"
    faulty("pd:die@2200")
    with pytest.raises(RunFailed, match="continue with: pdfe run --resume"):
        run(case, "schwarz", out=out, pd="faulty", checkpoint_every=1000)
    faulty("pd:die@2100")
    with pytest.raises(RunFailed, match="continue with: pdfe run --resume"):
        run(case, "schwarz", out=out, pd="faulty", overwrite=True, resume=out, checkpoint_every=1000)
    m = read_result(out).metrics
    assert "checkpoint.npz" in m["files"] and m["resumed_from_step"] == 2000 and m["checkpoints_written"] == 0
    again = run(case, "schwarz", out=out, overwrite=True, resume=out)
    assert again.metrics["resumed_from_step"] == 2000
    whole = run(case, "schwarz", out=tmp_path / "whole")
    for k in whole.keys():
        np.testing.assert_array_equal(again[k], whole[k], err_msg=k)
    assert not [d for d in Path(tempfile.gettempdir()).iterdir() if d.name.startswith(SOLVER_DIR_PREFIX)]


SHORT = ["--method", "fe", "--quiet", "--set", "time.t_end=2e-4", "--set", "metrics.tip_windows=[]"]
SHORT += ["--set", "time.snapshot_times=[1e-4]"]


def test_overwrite_of_another_tools_directory_is_refused_and_deletes_nothing(tmp_path, capsys):
    d = tmp_path / "r"
    d.mkdir()
    (d / "metrics.json").write_text(json.dumps({"status": "ok", "method": "x", "files": ["data.csv", "notes.txt"]}))
    for n in ("data.csv", "notes.txt"):
        (d / n).write_text("precious")
    assert main(["run", "free_vibration", "--out", str(d), "--overwrite", *SHORT]) == EXIT_BAD_INPUT
    assert "no pdfe mark" in capsys.readouterr().err
    assert sorted(p.name for p in d.iterdir()) == ["data.csv", "metrics.json", "notes.txt"]


def test_overwrite_removes_only_pdfes_own_files(tmp_path, capsys):
    """A pdfe result directory with a user's files in it, its metrics.json listing them too: only pdfe's
    files are replaced; the user's stay, whatever the list names."""
    d = tmp_path / "r"
    assert main(["run", "free_vibration", "--out", str(d), *SHORT]) == 0
    m = json.loads((d / "metrics.json").read_text())
    m["files"] += ["data.csv", "notes.txt", "../outside.txt"]
    (d / "metrics.json").write_text(json.dumps(m))
    for p in (d / "data.csv", d / "notes.txt", tmp_path / "outside.txt"):
        p.write_text("precious")
    assert main(["run", "free_vibration", "--out", str(d), "--overwrite", *SHORT]) == 0, capsys.readouterr().err
    assert all(p.read_text() == "precious" for p in (d / "data.csv", d / "notes.txt", tmp_path / "outside.txt"))
    assert read_result(d).metrics["status"] == "ok"


@pytest.mark.parametrize("kind", ["dangling-symlink", "under-a-dangling-symlink", "name-of-300", "a-file"])
def test_an_impossible_out_is_refused_before_the_run(tmp_path, capsys, kind):
    target = tmp_path / "gone"
    link = tmp_path / "link"
    link.symlink_to(target)
    out = {
        "dangling-symlink": link,
        "under-a-dangling-symlink": link / "r",
        "name-of-300": tmp_path / ("x" * 300),
        "a-file": tmp_path / "f",
    }[kind]
    (tmp_path / "f").write_text("")
    code = main(["run", "free_vibration", "--method", "schwarz", "--out", str(out), *SHORT[2:]])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT and "Traceback" not in err and "--out" in err, err
    assert not target.exists()
    words = {"name-of-300": "at most 255 bytes", "a-file": "is a file"}.get(kind, "symbolic link")
    assert words in err, err


def test_a_killed_solvers_ipc_directory_is_removed(tmp_path, faulty):
    """A solver SIGKILLed on the ipc peer link cannot remove its private directory: the manager does."""
    faulty("pd:die@300")
    case = load_case("free_vibration", SMALL)
    with pytest.raises(RunFailed, match="killed by SIGKILL"):
        run(case, "schwarz", out=tmp_path / "r", pd="faulty", transport={"peer_link": "ipc"})
    assert list(Path(tempfile.gettempdir()).iterdir()) == []


def test_directories_of_dead_processes_are_swept_at_the_next_start(tmp_path, monkeypatch):
    """What a SIGKILLed manager and its solvers left (their pid is gone) is removed when the next one starts;
    a live process's directory and another name are kept."""
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    dead = [tmp_path / f"{pre}{gone.pid}-abc123" for pre in (SOLVER_DIR_PREFIX, RUN_DIR_PREFIX)]
    live = tmp_path / f"{SOLVER_DIR_PREFIX}{os.getppid()}-abc123"
    other = tmp_path / f"mine-{gone.pid}-abc123"
    for d in [*dead, live, other]:
        d.mkdir()
        (d / "control.ipc").write_text("")
    mine = process_dir(SOLVER_DIR_PREFIX)
    process_dir(RUN_DIR_PREFIX).rmdir()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, other.name, mine.name])


def test_a_result_of_pdfe_before_the_mark_is_still_replaced_but_a_foreign_case_toml_is_not(tmp_path, capsys):
    """An earlier pdfe's result (metrics.json with a method but no result_format, a pdfe case.toml) is replaced by
    --overwrite, a user's file beside it kept; another tool's metrics.json beside a case.toml that is no pdfe case
    is refused."""
    d = tmp_path / "old"
    assert main(["run", "free_vibration", "--out", str(d), *SHORT]) == 0
    m = json.loads((d / "metrics.json").read_text())
    del m["result_format"]
    (d / "metrics.json").write_text(json.dumps({**m, "files": [*m["files"], "data.csv"]}))
    (d / "data.csv").write_text("precious")
    assert main(["run", "free_vibration", "--out", str(d), "--overwrite", *SHORT]) == 0, capsys.readouterr().err
    assert (d / "data.csv").read_text() == "precious" and read_result(d).metrics["result_format"] == 1
    other = tmp_path / "other"
    other.mkdir()
    (other / "metrics.json").write_text(json.dumps({"method": "fe", "files": ["case.toml"]}))
    (other / "case.toml").write_text('[solver]\nname = "not pdfe"\n')
    assert main(["run", "free_vibration", "--out", str(other), "--overwrite", *SHORT]) == EXIT_BAD_INPUT
    assert "its case.toml is not a pdfe case" in capsys.readouterr().err
    assert sorted(p.name for p in other.iterdir()) == ["case.toml", "metrics.json"]
