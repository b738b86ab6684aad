"""Start solver processes on free loopback ports and make sure they never outlive the manager."""

from __future__ import annotations

import ctypes
import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    """Linux: deliver SIGTERM to the child when the manager dies (even by SIGKILL)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class Launched:
    """A solver process started by the manager."""

    name: str
    process: subprocess.Popen
    endpoint: str
    stderr_path: Path

    def stderr_tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.stderr_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def stop(self, grace: float = 2.0) -> None:
        """SIGTERM, then SIGKILL after ``grace`` seconds."""
        p = self.process
        if p.poll() is None:
            if grace <= 0:
                p.kill()
                p.wait(5)
                return
            p.terminate()
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def start_solver(
    kind: str, case_path: Path, name: str, workdir: Path, role: str = "schwarz", cpu: int | None = None
) -> Launched:
    """Start ``pdfe serve KIND`` bound to a free loopback port (returns at once; see :func:`wait_ready`).

    ``cpu`` pins the process to one CPU (default: the OS schedules it)."""
    err_path = workdir / f"{name}.stderr"
    with open(err_path, "w") as err:
        cmd = [
            sys.executable, "-m", "coupling_manager.cli", "serve", kind,
            "--case", str(case_path), "--role", role,
            "--bind", "tcp://127.0.0.1:*", "--parent-pid", str(os.getpid()),
        ] + (["--cpu", str(cpu)] if cpu is not None else [])
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
    return Launched(name, proc, "", err_path)


def wait_ready(launched: Launched, startup_timeout: float = 60.0) -> Launched:
    """Wait for the ``PDFE-SERVING <endpoint>`` line; a process that exits or stays silent is an error."""
    proc = launched.process
    deadline = time.monotonic() + startup_timeout
    line = b""
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            break
        ready, _, _ = select.select([proc.stdout], [], [], 0.1)
        if ready:
            line = proc.stdout.readline()
            break
    text = line.decode(errors="replace").strip()
    if not text.startswith("PDFE-SERVING "):
        launched.stop()
        code = proc.poll()
        if code == 2:  # the child refused its input (same checks as in process): an input error here too
            raise ValueError(f"solver process {launched.name!r} refused the case:\n{launched.stderr_tail()}")
        raise RuntimeError(f"solver process {launched.name!r} did not start (exit code {code}):\n{launched.stderr_tail()}")
    launched.endpoint = text.split(" ", 1)[1]
    return launched


def launch_solver(kind: str, case_path: Path, name: str, workdir: Path, startup_timeout: float = 60.0, role: str = "schwarz", cpu: int | None = None) -> Launched:
    """Start a solver process and wait until it serves."""
    return wait_ready(start_solver(kind, case_path, name, workdir, role, cpu), startup_timeout)
