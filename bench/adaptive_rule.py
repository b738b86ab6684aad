"""The adaptive rule's parameters against cost and crack agreement, one full PD run and several adaptive ones
(docs/adaptive.md, section 5: how the defaults were chosen).

    python bench/adaptive_rule.py                                  # SPEC's plate, the default rule
    python bench/adaptive_rule.py --large --margin 8 12 16         # crack_branching_large, three margins
    python bench/adaptive_rule.py --threshold 3 4 --every 0.25 0.5 --ahead 0.002 0.003

Every combination of ``--every`` (us), ``--threshold`` and ``--margin`` (horizons) and ``--ahead`` (m: the starting
band's right interface ahead of the notch tip; default the case's band, or 3 mm) runs
``coupling_manager.adaptive.run_adaptive`` (both solvers in this process, one numba thread advised:
``NUMBA_NUM_THREADS=1``) against one full PD run on the same grid. Prints per setting the moves and their cost, the
loop's wall and CPU seconds (the CPU seconds compare settings on a shared machine), the wall ratio to full PD, the
PD share, and the crack agreement (tip difference, branching time difference, share of cracked nodes farther than
delta from the other crack: the issue's conditions are <= delta, <= 1 us, 0).
"""

from __future__ import annotations

import argparse
import itertools
import os

import pdfe
from pdfe.cases import load_case


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--large", action="store_true", help="the case crack_branching_large")
    ap.add_argument("--every", type=float, nargs="+", default=[None], help="schwarz.adapt_every (us)")
    ap.add_argument("--threshold", type=float, nargs="+", default=[None], help="schwarz.adapt_threshold (delta)")
    ap.add_argument("--margin", type=float, nargs="+", default=[None], help="schwarz.adapt_margin (delta)")
    ap.add_argument("--ahead", type=float, nargs="+", default=[None], help="starting band ahead of the tip (m)")
    ap.add_argument("--set", action="append", default=[], help="a case override KEY=VALUE")
    args = ap.parse_args()
    from pdfe.coupling_manager.adaptive import run_adaptive
    from pdfe.coupling_manager.plate_metrics import fracture_comparison

    name = "crack_branching_large" if args.large else "crack_branching"
    plain = load_case(name, args.set)
    tip = max(max(c.x0, c.x1) for c in plain.cracks)
    band = [] if plain.coupling.x_interface_right is not None else [f"coupling.x_interface={tip - 0.006}"]
    print(f"load average {os.getloadavg()[0]:.2f}; {name}")
    ref = pdfe.run(plain, "pd")
    t_pd = ref.metrics["loop_seconds"]
    print(f"full PD loop {t_pd:.2f} s; crack branching at {ref.metrics['crack_branching_time'] * 1e6:.2f} us")
    head = (
        f"{'every':>6} {'thr':>4} {'margin':>6} {'ahead':>6} {'moves':>5} {'moves s':>7} {'loop s':>7} {'cpu s':>6} "
        f"{'ratio':>6} {'share':>6} {'tip mm':>6} {'br us':>6} {'apart':>5} {'load':>5}"
    )
    print(head)
    for every, thr, mar, ahead in itertools.product(args.every, args.threshold, args.margin, args.ahead):
        over = list(args.set) + band + ["schwarz.adaptive=true"]
        d = plain.delta
        if every is not None:
            over.append(f"schwarz.adapt_every={every * 1e-6}")
        if thr is not None:
            over.append(f"schwarz.adapt_threshold={thr * d}")
        if mar is not None:
            over.append(f"schwarz.adapt_margin={mar * d}")
        if ahead is not None or plain.coupling.x_interface_right is None:
            over.append(f"coupling.x_interface_right={tip + (0.003 if ahead is None else ahead)}")
        case = load_case(name, over)
        r = run_adaptive(case)
        m = r.metrics()
        cmp = fracture_comparison(case, r.arrays(), lambda c, method: ref.arrays)
        br = abs(m["crack_branching_time"] - ref.metrics["crack_branching_time"]) * 1e6
        moves = sum(a["seconds"] for a in r.adaptations)
        x_r = case.coupling.x_interface_right - tip
        print(
            f"{'-' if every is None else every:>6} {'-' if thr is None else thr:>4} {'-' if mar is None else mar:>6} "
            f"{x_r * 1e3:6.1f} {len(r.adaptations):5d} {moves:7.2f} {m['loop_seconds']:7.2f} "
            f"{m['loop_cpu_seconds']:6.2f} {m['loop_seconds'] / t_pd:6.3f} {m['pd_share_mean']:6.3f} "
            f"{cmp['crack_tip_difference_max'] * 1e3:6.2f} {br:6.2f} {cmp['cracked_nodes_apart_share']:5.3f} "
            f"{os.getloadavg()[0]:5.2f}" + ("" if r.status == "ok" else f"  {r.status}")
        )


if __name__ == "__main__":
    main()
