"""Whether a busy-waiting solver has a CPU to itself: the shared-memory link spins only when it does.

Spinning on a sequence number is free when the spinner and its peer each have a CPU (the
spinner's CPU would idle anyway) and harmful when they do not: it takes the CPU from the peer or
from another program, and on an oversubscribed machine it turns a wait into starvation. A spin
that *failed* says nothing about which case holds (a slow peer step fails a spin on an idle
machine too), so the rule here looks at the machine instead: the kernel's instantaneous count of
runnable tasks, field 4 of ``/proc/loadavg`` (``nr_running``: every task running or waiting for a
CPU, the reader included), read with one ``pread`` (about 1.5 us).

While one solver waits for its peer's frame the peer is computing it, so the two of them account
for two runnable tasks (one when the peer is asleep on this side's frame). The others are what is
left: ``others = nr_running - 1 - (peer awake)``. There is room for both solvers to spin when
``others <= cpus - need`` (``cpus``: the CPUs this process may run on; ``need`` = 2 for the two solvers of the direct path, 3 for a solver of a relayed run beside the manager and the other solver). A moving average of that
test over samples (weight 1/8) makes :attr:`crowded` true once room was missing at 6 samples
in a row (or at most of the recent ones): a kernel thread, or the manager and the ZeroMQ I/O
threads busy for a moment at a chunk boundary, do not stop the spinning (with weight 1/4, three
samples, they did at about 1 % of the waits, each such sleep costing a wake-up of 100-200 us on
this VM); a CPU-bound program that keeps running does, within about 6 x 16 waits. On one CPU
there is never room (two spinners on one CPU only take turns).

Without ``/proc/loadavg`` (not Linux, or no procfs) the count is unknown and :attr:`crowded`
stays false: the link then spins at most its bounded budget per wait before it blocks, which
wastes at most that budget on a crowded machine. In a container whose ``/proc/loadavg`` is the
host's, a busy host makes every verdict crowded: the link then never spins (safe, slower).
``PDFE_SHM_SPIN`` overrides the verdict: ``auto`` (default, as above), ``always`` (never
crowded: cores reserved for the solvers, e.g. a pinned HPC job) or ``never`` (always crowded:
block like a socket).
"""

from __future__ import annotations

import os


class CpuRoom:
    """Samples ``nr_running`` and keeps the verdict: is there room for two busy-waiting solvers
    (``need`` = 2; 3 for a solver of a relayed run, which also leaves one to the manager and one to
    the other solver)?"""

    #: weight of the newest sample in the moving average
    WEIGHT = 0.125

    #: valid values of PDFE_SHM_SPIN
    MODES = ("auto", "always", "never")

    def __init__(self, cpus: int | None = None, path: str = "/proc/loadavg", mode: str | None = None, need: int = 2):
        mode = (os.environ.get("PDFE_SHM_SPIN", "auto") if mode is None else mode).strip().lower() or "auto"
        if mode not in self.MODES:
            raise ValueError(f"PDFE_SHM_SPIN={mode!r} is not valid; valid: {', '.join(self.MODES)}")
        self.mode = mode
        self.need = int(need)  # CPUs the busy parties need: 2 solvers, or 3 with the relaying manager
        if cpus is None:
            try:
                cpus = len(os.sched_getaffinity(0))
            except (AttributeError, OSError):
                cpus = os.cpu_count() or 1
        self.cpus = int(cpus)
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            self._fd = None
        self._missing = 0.0  # moving average of "no room at this sample" (0..1)
        self.samples = 0
        self.crowded_samples = 0

    @property
    def available(self) -> bool:
        """True when the runnable-task count can be read."""
        return self._fd is not None

    @property
    def crowded(self) -> bool:
        """True when room for both solvers was missing at more than half of the recent samples
        (always False with mode 'always', always True with 'never')."""
        if self.mode != "auto":
            return self.mode == "never"
        return self._missing > 0.5

    def runnable(self) -> int | None:
        """The kernel's count of runnable tasks now (``nr_running``, this one included), or None."""
        if self._fd is None:
            return None
        try:
            field = os.pread(self._fd, 128, 0).split()[3]
            return int(field.split(b"/")[0])
        except (OSError, IndexError, ValueError):
            return None

    def sample(self, peer_awake: bool = True) -> bool:
        """Take one sample (call while waiting for the peer: it is then computing, ``peer_awake``)
        and return :attr:`crowded`."""
        n = self.runnable() if self.mode == "auto" else None
        if n is None:
            return self.crowded
        others = n - 1 - (1 if peer_awake else 0)
        missing = others > self.cpus - self.need
        self.samples += 1
        self.crowded_samples += missing
        self._missing += self.WEIGHT * (float(missing) - self._missing)
        return self.crowded

    def close(self) -> None:
        """Close the file; later samples leave the verdict as it is."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
