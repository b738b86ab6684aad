"""Cost of coupling over ZeroMQ: Schwarz time-stepping loop over ZeroMQ / the same loop in process.

For SPEC cases 2 and 1 (case 1 last: 166,667 steps) it runs the Schwarz coupling --repeat times
in process and over ZeroMQ (two launched solver processes), and prints the medians of the
time-stepping loop, process start-up + handshake separately, messages per time step, the
per-step cost of the exchange, and a raw pyzmq PAIR ping-pong between two processes measured in
the same run. The last line is ``ratio <zmq loop / inproc loop>`` for case 1.

Usage: python bench/cosim_overhead.py [--repeat 3] [--t-end-case1 25e-3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

from pdfe.cases import load_case
from pdfe.coupling_manager.endpoints import ZmqEndpoint
from pdfe.coupling_manager.runner import RunOptions, run_case

ECHO = """
import sys, zmq
ctx = zmq.Context(); s = ctx.socket(zmq.PAIR); port = s.bind_to_random_port("tcp://127.0.0.1")
print(port, flush=True)
while True:
    m = s.recv()
    if m == b"stop":
        break
    s.send(m)
"""


def ping_pong(n: int = 5000, batches: int = 5) -> float:
    """Median round trip (s) of 8 float64 over a ZeroMQ PAIR socket to another process."""
    p = subprocess.Popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True)
    port = int(p.stdout.readline())
    s = zmq.Context.instance().socket(zmq.PAIR)
    s.connect(f"tcp://127.0.0.1:{port}")
    msg = np.zeros(8).tobytes()
    for _ in range(200):
        s.send(msg)
        s.recv()
    rtts = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(n):
            s.send(msg)
            s.recv()
        rtts.append((time.perf_counter() - t0) / n)
    s.send(b"stop")
    p.wait(5)
    s.close(0)
    return statistics.median(rtts)


class CountingEndpoint(ZmqEndpoint):
    """Counts the manager's requests (one per send)."""

    sent = 0

    def send(self, msg, arrays=None):
        CountingEndpoint.sent += 1
        super().send(msg, arrays)


def bench_case(name: str, overrides: list[str], repeat: int, out: Path) -> float:
    case = load_case(name, overrides + ["time.snapshot_times=[]", "metrics.tip_windows=[]"])
    steps = case.n_steps
    loops = {"inproc": [], "zmq": []}
    setups, msgs, waits = [], [], []
    import pdfe.coupling_manager.schwarz as sch

    sch.ZmqEndpoint = CountingEndpoint  # count messages without touching the product code path
    for r in range(repeat):
        for transport in ("inproc", "zmq"):
            CountingEndpoint.sent = 0
            m = run_case(case, "schwarz", out / f"{name}-{transport}-{r}", RunOptions(quiet=True, transport=transport))
            loops[transport].append(m["loop_seconds"])
            if transport == "zmq":
                setups.append(m["setup_seconds"])
                msgs.append(CountingEndpoint.sent)
                mode = m["schwarz_mode"]
                waits.append({k: m.get(f"peer_wait_{k}", float("nan")) for k in ("fe", "pd")})
    li, lz = statistics.median(loops["inproc"]), statistics.median(loops["zmq"])
    print(f"{name}: {steps} steps, Schwarz mode {mode}, repeats {repeat}")
    print(f"  in-process loop  median {li:8.3f} s  ({1e6 * li / steps:6.1f} us/step)  runs {[round(x, 3) for x in loops['inproc']]}")
    print(f"  ZeroMQ loop      median {lz:8.3f} s  ({1e6 * lz / steps:6.1f} us/step)  runs {[round(x, 3) for x in loops['zmq']]}")
    print(f"  start-up + handshake (2 processes) median {statistics.median(setups):.3f} s")
    print(
        f"  messages per step: 2 solver<->solver frames (one each way, 8-48 B of float64) + "
        f"{statistics.median(msgs) / steps:.4f} manager requests (chunked run/history)"
    )
    print(f"  ZeroMQ - in-process per step: {1e6 * (lz - li) / steps:+.1f} us")
    w = waits[len(waits) // 2]
    print(
        f"  per-message latency left exposed (time a solver waits for its peer's frame, per step): "
        f"FE {1e6 * w['fe'] / steps:.1f} us, PD {1e6 * w['pd'] / steps:.1f} us"
    )
    return lz / li


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--t-end-case1", type=float, default=25e-3, help="shorten case 1 for a quick look")
    args = ap.parse_args()
    os.environ.setdefault("PDFE_CACHE", tempfile.mkdtemp(prefix="pdfe-bench-cache-"))
    out = Path(tempfile.mkdtemp(prefix="pdfe-bench-"))
    rtt = ping_pong()
    print(f"raw pyzmq PAIR ping-pong, 8 float64, two processes: round trip median {1e6 * rtt:.1f} us (one way ~{0.5e6 * rtt:.1f} us)")
    r2 = bench_case("wave_propagation", [], args.repeat, out)
    print(f"  ratio case 2: {r2:.3f}")
    r1 = bench_case("free_vibration", [f"time.t_end={args.t_end_case1}"], args.repeat, out)
    rtt2 = ping_pong()
    print(f"raw pyzmq ping-pong again after the runs: {1e6 * rtt2:.1f} us")
    print(f"ratio {r1:.3f}")


if __name__ == "__main__":
    main()
