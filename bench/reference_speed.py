"""Wall time of the full case-1 reference runs (166,667 steps): PD on 5,001 nodes, FE on 1,001.

Prints the median of --repeat runs of the time-stepping loop (solver construction and its
critical-dt eigenvalue reported separately) and steps per second, for the numpy step and the
compiled one (``PDFE_KERNELS``; ``bench/kernel_speed.py`` compares both with a compiled loop).
Usage: python bench/reference_speed.py [--repeat 3] [--kernels numpy,numba]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from pdfe.cases import load_case
from pdfe.coupling_manager.recording import Recorder, StepClock
from pdfe.coupling_manager.runner import march
from pdfe.solvers.factory import build_fe, build_pd


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--kernels", default="numpy,numba", help="PDFE_KERNELS values to time")
    args = ap.parse_args()
    case = load_case("free_vibration")
    print(f"load average {open('/proc/loadavg').read().split()[:3]} at the start")
    for policy in args.kernels.split(","):
        os.environ["PDFE_KERNELS"] = policy
        for model, build in (("pd", build_pd), ("fe", build_fe)):
            builds, loops = [], []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                s = build(case)
                s.history.reserve(case.n_steps + 1)
                t1 = time.perf_counter()
                march(s, StepClock(Recorder(case, [s], [s.describe()]), case.n_steps))
                t2 = time.perf_counter()
                builds.append(t1 - t0)
                loops.append(t2 - t1)
            loop = statistics.median(loops)
            print(
                f"{model} ({s.kernel} step): {s.mass.size} dofs, {case.n_steps} steps, loop median {loop:.2f} s "
                f"({case.n_steps / loop:,.0f} steps/s, {1e6 * loop / case.n_steps:.1f} us/step), "
                f"build median {statistics.median(builds):.3f} s, runs {args.repeat}"
            )


if __name__ == "__main__":
    main()
