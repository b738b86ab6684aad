"""Splice mesh-refinement study (paper Figs. 14-15): reflected amplitude R (case 2) and tip error (case 1).

Usage:  python bench/splice_study.py [--fast] [--case1] [--variant symmetric] [--fe-volume interpolated]

Case 2 at equal spacing dx = 1e-3, 5e-4, 2.5e-4 m (and the case's own grids), R against the PD
reference and the impedance-mismatch estimate A1 |v_FE - v_PD| / (v_FE + v_PD) (m). ``--fast``
runs case 2 on a 1 m bar with x_I = 0.75 m (same R: nothing returns from x = 0 by 1.2 ms).
``--case1`` adds the 25 ms free-vibration tip errors (slow: about a minute per mesh).
References are cached in $PDFE_CACHE (default ~/.cache/pdfe).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pdfe.cases.loader import load_case
from pdfe.coupling_manager.runner import RunOptions, run_case
from pdfe.solvers.dispersion import reflection_estimate
from pdfe.solvers.splice import build_splice

PAPER_R_5E4 = 0.65e-9  # m, paper Sect. 4.3.2 at dx = 5e-4 m


def run(name: str, overrides: list[str]) -> tuple[dict, object]:
    """Run the splice method on ``name`` with ``overrides``; return (metrics, case)."""
    case = load_case(name, overrides)
    with tempfile.TemporaryDirectory() as d:
        met = run_case(case, "splice", Path(d) / "out", RunOptions(quiet=True))
    return met, case


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help="case 2 on a 1 m bar (same R)")
    ap.add_argument("--case1", action="store_true", help="also the 25 ms case-1 tip errors")
    ap.add_argument("--variant", default="nonsymmetric", choices=["nonsymmetric", "symmetric"])
    ap.add_argument("--fe-volume", default="tributary", choices=["tributary", "interpolated"])
    args = ap.parse_args()
    common = [f"splice.variant={args.variant}", f"splice.fe_volume={args.fe_volume}"]
    red = ["geometry.L=1.0", "coupling.x_interface=0.75", "time.t_end=1.2e-3"] if args.fast else []

    print(f"case 2, splice {args.variant}/{args.fe_volume}{' (1 m bar)' if args.fast else ''}; paper: R = 0.65e-9 m at dx = 5e-4 m")
    print(f"{'FE dx (m)':>11} {'PD dx (m)':>10} {'dt_crit (s)':>12} {'R (m)':>10} {'R %':>9} {'R_est (m)':>10} {'R/R_est':>8} {'R/paper':>8} {'transm. (m)':>11} {'wall s':>7}")
    grids = [(None, None), ("1e-3", "1e-3"), ("5e-4", "5e-4"), ("2.5e-4", "2.5e-4")]
    for fe, pd in grids:
        ov = common + red + ([f"fe.dx={fe}", f"pd.dx={pd}"] if fe else [])
        t0 = time.perf_counter()
        met, case = run("wave_propagation", ov)
        est = reflection_estimate(case)["R_estimate"]
        R = met["reflected_amplitude_R"]
        dtc = build_splice(case).dt_critical
        print(
            f"{case.fe_dx:11.4g} {case.pd_dx:10.4g} {dtc:12.4g} {R:10.3e} {met['reflected_amplitude_R_percent']:9.2e} {est:10.3e} "
            f"{R / est:8.2f} {R / PAPER_R_5E4:8.1f} {met['transmitted_error']:11.3e} {time.perf_counter() - t0:7.1f}"
        )
    if args.case1:
        print("\ncase 1 (25 ms), tip error / u0 against the PD reference on the same PD grid")
        print(f"{'FE dx (m)':>11} {'PD dx (m)':>10} {'tip':>9} {'5.0ms':>9} {'5.6ms':>9} {'11ms':>9} {'22.3ms':>9} {'vs exact':>9} {'energy dev':>10}")
        for fe, pd in [(None, None), ("2e-4", "2e-4"), ("5e-4", "5e-4"), ("2.5e-4", "2.5e-4")]:
            met, case = run("free_vibration", common + ([f"fe.dx={fe}", f"pd.dx={pd}"] if fe else []))
            print(
                f"{case.fe_dx:11.4g} {case.pd_dx:10.4g} {met['tip_error']:9.2e} {met['tip_error_5ms']:9.2e} {met['tip_error_5.6ms']:9.2e} "
                f"{met['tip_error_11ms']:9.2e} {met['tip_error_22.3ms']:9.2e} {met['tip_error_vs_exact']:9.2e} {met['energy_max_relative_deviation']:10.2e}"
            )


if __name__ == "__main__":
    main()
