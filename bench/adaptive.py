"""The adaptive PD zone against full PD on the crack-branching plate, one run each (docs/adaptive.md).

    python bench/adaptive.py                      # SPEC's plate (m = 3): full PD, then adaptive in process
    python bench/adaptive.py --large              # the case crack_branching_large (twice as long and high)
    python bench/adaptive.py --set schwarz.adapt_margin=0.012     # any case override

The adaptive run starts with PD on the case's band (crack_branching_large: [-56, -47] mm; crack_branching has
none: [-6, 3] mm, 6 mm behind and 3 mm ahead of the notch tip; bench/adaptive_rule.py varies it) and moves its right
interface ahead of the damage (``coupling_manager.adaptive.run_adaptive``, both solvers in this process). Prints the
load average, the loop times (``loop_seconds``: the time stepping with the damage samples and the moves, without
building the solvers) and their ratio, the CPU seconds of the loops (the adaptive loop's measured, full PD's
its run's CPU time times its loop's share of the wall time: a ratio less sensitive to a shared machine's load),
every adaptation (time, where to, elements handed over, energy change, its
cost), the PD share, and the crack metrics side by side with the comparison of
``plate_metrics.fracture_comparison``.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import pdfe
from pdfe.cases import load_case

SHOWN = [
    ("crack_initiation_time", 1e6, "us"),
    ("crack_branching_time", 1e6, "us"),
    ("crack_branching_x", 1e3, "mm"),
    ("crack_tip_x_final", 1e3, "mm"),
    ("crack_length", 1e3, "mm"),
    ("broken_bonds", 1.0, "-"),
    ("fracture_energy_nominal_over_G0_length", 1.0, "-"),
]
COMPARED = [
    ("crack_tip_difference_max", 1e3, "mm"),
    ("cracked_nodes_differing_share", 1.0, "-"),
    ("cracked_nodes_apart_share", 1.0, "-"),
    ("crack_set_distance_max", 1e3, "mm"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--large", action="store_true", help="the case crack_branching_large (twice as long and high)")
    ap.add_argument("--set", action="append", default=[], help="a case override KEY=VALUE")
    args = ap.parse_args()
    from pdfe.coupling_manager.adaptive import run_adaptive
    from pdfe.coupling_manager.plate_metrics import fracture_comparison

    name = "crack_branching_large" if args.large else "crack_branching"
    plain = load_case(name, args.set)
    tip = max(max(c.x0, c.x1) for c in plain.cracks)
    band = (
        []
        if plain.coupling.x_interface_right is not None
        else [
            f"coupling.x_interface={tip - 0.006}",
            f"coupling.x_interface_right={tip + 0.003}",
        ]
    )
    case = load_case(name, args.set + band + ["schwarz.adaptive=true"])
    print(
        f"load average {os.getloadavg()[0]:.2f}; plate {case.geometry.Lx * 1e3:.0f} x {case.geometry.Ly * 1e3:.0f} mm"
    )
    c0 = time.process_time()
    ref = pdfe.run(case, "pd")
    cpu_pd = time.process_time() - c0  # setup and loop: its loop's share by the wall times (about)
    r = run_adaptive(case)
    m, mr = r.metrics(), ref.metrics
    t_pd, t_ad = mr["loop_seconds"], m["loop_seconds"]
    moves = sum(a["seconds"] for a in r.adaptations)
    print(f"loop seconds: full PD {t_pd:.2f}, adaptive {t_ad:.2f} (moves {moves:.2f}); ratio {t_ad / t_pd:.3f}")
    cpu_pd *= t_pd / (t_pd + mr.get("setup_seconds", 0.0))
    print(
        f"loop CPU seconds: full PD about {cpu_pd:.2f}, adaptive {m['loop_cpu_seconds']:.2f}; ratio about "
        f"{m['loop_cpu_seconds'] / cpu_pd:.3f}; load average now {os.getloadavg()[0]:.2f}"
    )
    print(
        f"status {r.status}; PD share start {r.share[0]:.3f}, final {m['pd_share_final']:.3f}, "
        f"time-mean {m['pd_share_mean']:.3f}"
    )
    print(f"{'t (us)':>8} {'x_Ib from':>10} {'to (mm)':>9} {'elements':>9} {'PD nodes':>9} {'dE/E':>10} {'s':>6}")
    for a in r.adaptations:
        to = "edge" if math.isinf(a["x_right_to"]) else f"{a['x_right_to'] * 1e3:.2f}"
        print(
            f"{a['t'] * 1e6:8.2f} {a['x_right_from'] * 1e3:10.2f} {to:>9} {a['elements']:9d} {a['pd_nodes_added']:9d} "
            f"{a['energy_change_rel']:10.2e} {a['seconds']:6.2f}"
        )
    cmp = fracture_comparison(case, r.arrays(), lambda c, method: ref.arrays)
    print(f"{'quantity':<42} {'full PD':>10} {'adaptive':>10}")
    for k, s, u in SHOWN:
        print(f"{k + ' (' + u + ')':<42} {mr.get(k, math.nan) * s:10.3f} {m.get(k, math.nan) * s:10.3f}")
    for k, s, u in COMPARED:
        print(f"{k + ' (' + u + ')':<42} {'':>10} {cmp.get(k, math.nan) * s:10.3f}")


if __name__ == "__main__":
    main()
