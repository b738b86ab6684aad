"""The PMB bond kernel's cost: ns per bond per force evaluation on 1 and 2 threads, against minimal compiled
loops of the same law written here, and the memory per bond.

    python bench/bond_kernel.py            # the benchmark plate at m = 3 (36,000 nodes, 637,000 bonds)
    python bench/bond_kernel.py --m 4      # m = 4 (64,000 nodes, 2.0 million bonds)

The plate of SPEC "Fracture" (pre-notch broken, no-fail rows) at a displacement of random stretches
below s0 (nothing breaks while timing, every intact bond is evaluated). Timed, interleaved over
--rounds rounds (the machine is shared: compare within a round), medians of wall time:

* ``pdfe``      - :meth:`pdfe.solvers.plate.pmb.PMBForce.evaluate`: the forward pass (stretch, breaking
                  test, pair force, energies per node), the gather pass (each node sums its row) and
                  the energy totals, as a step calls it;
* ``step``      - the whole solver step (``step()`` + ``commit()``: Verlet updates, load, history);
* ``node-loop`` - minimal: every node computes the PMB force of each of its bonds itself (each bond
                  twice, parallel, deterministic; the same arithmetic), no state, no energy;
* ``pair-loop`` - minimal: one serial loop over bonds, each computed once and scattered to both nodes
                  (not parallel, not deterministic across threads), no state, no energy.

Prints ns per bond per evaluation (wall time; on one thread also CPU time, which another engineer's
process on the same core disturbs less) and the ratios to the minimal loops, the bitwise check pdfe ==
node-loop forces (both sum the same terms in the same order) and the memory per bond.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from math import sqrt

import numba
import numpy as np
from numba import njit, prange
from numba import uint64 as U

from pdfe.solvers.plate.branching import branching_plate
from pdfe.solvers.plate.pmb import BROKEN


@njit(parallel=True, fastmath=False, boundscheck=False, cache=True)
def node_loop(x, u, ptr, other, length, inv_length, weight, broken, f):
    """Minimal deterministic PMB force: node i evaluates every bond of its row itself (N)."""
    n = ptr.size - 1
    for ii in prange(n):
        i = U(ii)
        f0 = 0.0
        f1 = 0.0
        for kk in range(ptr[i], ptr[i + U(1)]):
            k = U(kk)
            if broken[k]:
                continue
            j = U(other[k])
            y0 = (x[U(2) * j] - x[U(2) * i]) + (u[U(2) * j] - u[U(2) * i])
            y1 = (x[U(2) * j + U(1)] - x[U(2) * i + U(1)]) + (u[U(2) * j + U(1)] - u[U(2) * i + U(1)])
            big = sqrt(y0 * y0 + y1 * y1)
            t = weight[k] * ((big - length[k]) * inv_length[k]) / big
            f0 += t * y0
            f1 += t * y1
        f[U(2) * i] = f0
        f[U(2) * i + U(1)] = f1


@njit(fastmath=False, boundscheck=False, cache=True)
def pair_loop(x, u, bi, bj, length, inv_length, weight, broken, f):
    """Minimal serial PMB force: each bond once, scattered to both nodes (N)."""
    f[:] = 0.0
    for pp in range(bi.size):
        p = U(pp)
        if broken[p]:
            continue
        i, j = U(bi[p]), U(bj[p])
        y0 = (x[U(2) * j] - x[U(2) * i]) + (u[U(2) * j] - u[U(2) * i])
        y1 = (x[U(2) * j + U(1)] - x[U(2) * i + U(1)]) + (u[U(2) * j + U(1)] - u[U(2) * i + U(1)])
        big = sqrt(y0 * y0 + y1 * y1)
        t = weight[p] * ((big - length[p]) * inv_length[p]) / big
        f[U(2) * i] += t * y0
        f[U(2) * i + U(1)] += t * y1
        f[U(2) * j] -= t * y0
        f[U(2) * j + U(1)] -= t * y1


def _time(fn, inner: int, clock=time.perf_counter) -> float:
    t0 = clock()
    for _ in range(inner):
        fn()
    return (clock() - t0) / inner


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--m", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--inner", type=int, default=10)
    args = ap.parse_args()

    load = os.getloadavg()[0]
    s = branching_plate(args.m, backend="numba", threads=None)
    r, p = s.rows, s.pmb
    nb = r.n_bonds
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, s.x.size) * 0.2 * p.s0 * r.length.min() / 2  # |s| < 0.4 s0: nothing breaks
    st = s._st_c.copy()
    out, f = st.copy(), np.empty(s.x.size)
    # the minimal loops' data: full rows (other node, length, weight, broken) and the bond list
    ptr, pid, sign = r.full_rows()
    bi, bj = r.i(), r.j.astype(np.int64)
    other = np.where(sign > 0, bj[pid], bi[pid]).astype(np.int32)
    h_len, h_inv, h_w = (np.ascontiguousarray(a[pid]) for a in (r.length, r.inv_length, r.weight))
    h_broken = np.ascontiguousarray((st[pid] & BROKEN) != 0)
    p_broken = (st & BROKEN) != 0
    x = p.x
    f_node, f_pair = np.empty_like(f), np.empty_like(f)

    runs = {
        "pdfe": lambda: p.evaluate(u, st, out, f),
        "step": lambda: (s.step(), s.commit()),
        "node-loop": lambda: node_loop(x, u, ptr, other, h_len, h_inv, h_w, h_broken, f_node),
        "pair-loop": lambda: pair_loop(x, u, bi, bj, r.length, r.inv_length, r.weight, p_broken, f_pair),
    }
    for fn in runs.values():  # compile, warm caches
        fn()
    med = {}
    for threads in (1, 2):
        if threads > numba.config.NUMBA_NUM_THREADS:
            continue
        numba.set_num_threads(threads)
        p.threads = threads
        times = {k: [] for k in runs}
        cpu = {k: [] for k in runs}
        for _ in range(args.rounds):
            for k, fn in runs.items():
                if k == "pair-loop" and threads > 1:
                    continue
                times[k].append(_time(fn, args.inner))
                if threads == 1:
                    cpu[k].append(_time(fn, args.inner, time.process_time))
        med[threads] = {k: statistics.median(v) for k, v in times.items() if v}
        if threads == 1:
            cpu1 = {k: statistics.median(v) for k, v in cpu.items() if v}
    p.evaluate(u, st, out, f)
    node_loop(x, u, ptr, other, h_len, h_inv, h_w, h_broken, f_node)
    pair_loop(x, u, bi, bj, r.length, r.inv_length, r.weight, p_broken, f_pair)
    print(
        f"PMB bond kernel, m = {args.m}: {r.n_nodes} nodes, {nb} bonds ({s.notched} broken by the pre-notch); "
        f"medians of {args.rounds} rounds x {args.inner} calls; load average before: {load:.2f}"
    )
    print(
        f"{'threads':>8} {'pdfe ns/bond':>13} {'step ns/bond':>13} {'node-loop':>10} {'pair-loop':>10} "
        f"{'pdfe/node':>10} {'pdfe/pair':>10}"
    )
    pair1 = med[1]["pair-loop"]
    for threads, m in med.items():
        ns = {k: v / nb * 1e9 for k, v in m.items()}
        print(
            f"{threads:>8} {ns['pdfe']:13.2f} {ns['step']:13.2f} {ns['node-loop']:10.2f} "
            f"{ns.get('pair-loop', pair1 / nb * 1e9):10.2f} {m['pdfe'] / m['node-loop']:10.3f} "
            f"{m['pdfe'] / pair1:10.3f}"
        )
    ns1 = {k: v / nb * 1e9 for k, v in cpu1.items()}
    print(
        f"1 thread, CPU time (less sensitive to a busy machine): pdfe {ns1['pdfe']:.2f}, step {ns1['step']:.2f}, "
        f"node-loop {ns1['node-loop']:.2f}, pair-loop {ns1['pair-loop']:.2f} ns/bond; pdfe/node "
        f"{cpu1['pdfe'] / cpu1['node-loop']:.3f}, pdfe/pair {cpu1['pdfe'] / cpu1['pair-loop']:.3f}"
    )
    if 2 in med:
        print(
            f"speed-up 2 threads / 1: pdfe {med[1]['pdfe'] / med[2]['pdfe']:.2f}, "
            f"node-loop {med[1]['node-loop'] / med[2]['node-loop']:.2f}"
        )
    print(
        f"pdfe forces == node-loop forces bitwise: {f.tobytes() == f_node.tobytes()}; "
        f"max |pair-loop - pdfe| / max |f| = {np.max(np.abs(f_pair - f)) / np.max(np.abs(f)):.2e}"
    )
    arrays = {
        "j": r.j,
        "length": r.length,
        "inv_length": r.inv_length,
        "weight": r.weight,
        "back": r.back,
        "states (committed, trial)": np.concatenate([s._st_c, s._st_tr]),
        "pair forces": p.fp,
    }
    step_bytes = sum(a.nbytes for a in arrays.values())
    per_node = r.fptr.nbytes + r.bptr.nbytes + 3 * 8 * r.n_nodes + p.x.nbytes
    held = step_bytes + s.bond_weight.nbytes + s.notched_mask.nbytes + s._no_fail.nbytes
    print(
        f"memory per bond: the step's arrays {step_bytes / nb:.1f} B ("
        + ", ".join(f"{k} {a.nbytes / nb:.1f}" for k, a in arrays.items())
        + f"); all the solver keeps per bond {held / nb:.1f} B; per node {per_node / r.n_nodes:.0f} B of rows, buffers"
    )


if __name__ == "__main__":
    main()
