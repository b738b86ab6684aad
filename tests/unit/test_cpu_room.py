"""CpuRoom: the verdict 'is there a CPU for each of two busy-waiting solvers' from the kernel's
runnable-task count, read from files written here in /proc/loadavg's format."""

from __future__ import annotations

import pytest

from pdfe.protocols.cpu_room import CpuRoom


def _flip() -> int:
    """Samples of 'no room' in a row after which the verdict is crowded: 1 - (1 - w)^n > 1/2."""
    n, missing = 0, 0.0
    while missing <= 0.5:
        n += 1
        missing += CpuRoom.WEIGHT * (1.0 - missing)
    return n


def _room(tmp_path, running: int, cpus: int) -> tuple[CpuRoom, object]:
    f = tmp_path / "loadavg"
    f.write_text(f"0.50 0.40 0.30 {running}/123 4567\n")
    return CpuRoom(cpus=cpus, path=str(f)), f


def test_two_solvers_on_two_cpus_have_room(tmp_path):
    room, _ = _room(tmp_path, running=2, cpus=2)  # this solver and its computing peer
    assert room.runnable() == 2
    assert not any(room.sample(peer_awake=True) for _ in range(20))
    assert room.samples == 20 and room.crowded_samples == 0


def test_a_busy_program_makes_it_crowded_and_leaving_frees_it(tmp_path):
    room, f = _room(tmp_path, running=3, cpus=2)
    n = _flip()
    assert n > 2  # one kernel thread seen at a sample or two does not stop the spinning
    verdicts = [room.sample() for _ in range(n + 1)]
    assert verdicts == [False] * (n - 1) + [True, True]
    f.write_text("0.50 0.40 0.30 2/123 4567\n")
    verdicts = [room.sample() for _ in range(3 * n)]
    assert verdicts[0] is True and verdicts[-1] is False


def test_an_asleep_peer_is_not_counted_as_running(tmp_path):
    room, _ = _room(tmp_path, running=2, cpus=2)  # this solver + one other program; the peer sleeps
    n = _flip()
    assert [room.sample(peer_awake=False) for _ in range(n)] == [False] * (n - 1) + [True]
    room2, _ = _room(tmp_path, running=2, cpus=2)  # the same count with the peer computing: just the two solvers
    assert not any(room2.sample(peer_awake=True) for _ in range(n))


def test_one_cpu_never_has_room(tmp_path):
    room, _ = _room(tmp_path, running=1, cpus=1)
    for _ in range(_flip()):
        room.sample(peer_awake=False)
    assert room.crowded


@pytest.mark.parametrize("text", ["", "garbage\n", "1 2 3 x/y 5\n"])
def test_an_unreadable_count_leaves_the_verdict_alone(tmp_path, text):
    f = tmp_path / "loadavg"
    f.write_text(text)
    room = CpuRoom(cpus=2, path=str(f))
    assert room.runnable() is None and room.sample() is False and room.samples == 0


def test_no_such_file_means_no_verdict(tmp_path):
    room = CpuRoom(cpus=2, path=str(tmp_path / "missing"))
    assert not room.available and room.sample() is False
    room.close()


def test_the_real_count_is_readable_on_linux():
    room = CpuRoom()
    n = room.runnable()
    assert room.cpus >= 1
    if room.available:
        assert n is not None and n >= 1  # this process is running while it reads
    room.close()


@pytest.mark.parametrize("mode,crowded", [("always", False), ("never", True), (" Always ", False)])
def test_pdfe_shm_spin_overrides_the_count(tmp_path, monkeypatch, mode, crowded):
    monkeypatch.setenv("PDFE_SHM_SPIN", mode)
    f = tmp_path / "loadavg"
    f.write_text("0.50 0.40 0.30 9/123 4567\n" if not crowded else "0.50 0.40 0.30 1/123 4567\n")
    room = CpuRoom(cpus=2, path=str(f))
    assert [room.sample() for _ in range(3 * _flip())][-1] is crowded and room.crowded is crowded


def test_a_bad_pdfe_shm_spin_is_refused_naming_it(monkeypatch):
    monkeypatch.setenv("PDFE_SHM_SPIN", "sometimes")
    with pytest.raises(ValueError, match="PDFE_SHM_SPIN='sometimes' is not valid; valid: auto, always, never"):
        CpuRoom()


def test_a_relayed_solver_needs_a_cpu_for_each_of_three(tmp_path):
    """need=3 (a solver of a relayed run: itself, the manager, the other solver): never room on 2
    CPUs, whatever runs; on 4 CPUs room while at most one more task than the manager runs."""
    f2 = tmp_path / "loadavg2"
    f2.write_text("0.50 0.40 0.30 2/123 4567\n")  # this solver and the manager: the other solver asleep
    room2 = CpuRoom(cpus=2, path=str(f2), need=3)
    verdicts = [room2.sample(peer_awake=True) for _ in range(_flip())]
    assert verdicts[-1] and not verdicts[0] and room2.crowded_samples == room2.samples
    f = tmp_path / "loadavg4"
    f.write_text("0.50 0.40 0.30 3/123 4567\n")  # this solver, the manager and the other solver at work
    room4 = CpuRoom(cpus=4, path=str(f), need=3)
    assert not any(room4.sample(peer_awake=True) for _ in range(20))
    f.write_text("0.50 0.40 0.30 4/123 4567\n")  # and one more program
    assert [room4.sample(peer_awake=True) for _ in range(3 * _flip())][-1]


@pytest.mark.parametrize("value,ok", [("0", False), ("1", True), ("", False)])
def test_pdfe_prewake_switches_the_pre_wake(monkeypatch, value, ok):
    from pdfe.protocols.shm_control import prewake_enabled

    monkeypatch.setenv("PDFE_PREWAKE", value)
    assert prewake_enabled() is ok


def test_a_bad_pdfe_prewake_is_refused_naming_it(monkeypatch):
    from pdfe.protocols.shm_control import prewake_enabled

    monkeypatch.setenv("PDFE_PREWAKE", "yes")
    with pytest.raises(ValueError, match=r"PDFE_PREWAKE='yes' is not valid; valid: 0 \(default.*\), 1 \(pre-wake the solver asked next\)"):
        prewake_enabled()
