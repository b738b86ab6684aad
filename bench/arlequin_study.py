"""Arlequin parameter studies of SPEC case 2 (paper Figs. 10-11): reflected amplitude R (m).

Prints tables of R = max |u_c - u_PD,ref| at t = 1.2e-3 s over the PD nodes right of the coupling
zone, for mesh refinement (equal spacing), penalty kappa (nodal N/m) and overlap width, and the
critical time step against kappa. Run:  python bench/arlequin_study.py [--quick]
Runs stop at t = 1.2e-3 s (the metric time). References are cached in $PDFE_CACHE.
"""

from __future__ import annotations

import sys
import time

from pdfe.cases.loader import load_case
from pdfe.coupling_manager.runner import compute_metrics, run_monolithic
from pdfe.solvers.arlequin import assemble, build_arlequin, critical_dt, free_mask


def reflected(overrides: list[str]) -> tuple[float, float]:
    """R (m) and the transmitted error (m) of case 2 with ``overrides``; nan if refused."""
    case = load_case("wave_propagation", ["time.t_end=1.2e-3", *overrides])
    try:
        solver = build_arlequin(case)
    except ValueError as err:
        print(f"    refused: {str(err)[:160]}...")
        return float("nan"), float("nan")
    res = run_monolithic(case, solver)
    m = compute_metrics(case, "arlequin", res, solver.coupling_zone)
    return m["reflected_amplitude_R"], m.get("transmitted_error", float("nan"))


def table(title: str, rows: list[tuple[str, list[str]]]) -> None:
    print(f"\n{title}\n{'':28s} {'R (m)':>10s} {'R/1e-4 m':>9s} {'transm. (m)':>11s}")
    for label, ov in rows:
        t = time.perf_counter()
        r, tr = reflected(ov)
        print(f"{label:28s} {r:10.3e} {100 * r / 1e-4:8.4f}% {tr:11.3e}   ({time.perf_counter() - t:.1f} s)", flush=True)


def main(quick: bool = False) -> None:
    meshes = [1e-3, 5e-4] if quick else [1e-3, 5e-4, 2.5e-4]
    table("mesh (equal spacing, 3 elements, linear, kappa 1e6 N/m)",
          [(f"dx = {dx:g}", [f"fe.dx={dx}", f"pd.dx={dx}"]) for dx in meshes])
    table("mesh (equal spacing, overlap 12 mm, linear, kappa 1e6)",
          [(f"dx = {dx:g}, {round(12e-3 / dx)} el", [f"fe.dx={dx}", f"pd.dx={dx}", f"arlequin.overlap_elements={round(12e-3 / dx)}"]) for dx in meshes])
    table("kappa (default grids FE 3.3e-3 / PD 1e-3, 3 elements, linear)",
          [(f"kappa = {k:.0e}", [f"arlequin.kappa={k}"]) for k in (1e4, 1e5, 1e6, 1e7, 1e8)])
    table("kappa (equal dx = 1e-3, 3 elements, linear)",
          [(f"kappa = {k:.0e}", ["fe.dx=1e-3", f"arlequin.kappa={k}"]) for k in (1e4, 1e5, 1e6, 1e7, 1e8)])
    table("overlap (equal dx = 1e-3, linear, kappa 1e6)",
          [(f"{n} elements", ["fe.dx=1e-3", f"arlequin.overlap_elements={n}"]) for n in (1, 3, 6, 12, 24)])
    table("overlap (default grids, linear, kappa 1e6)",
          [(f"{n} elements", [f"arlequin.overlap_elements={n}"]) for n in (1, 3, 6)])
    table("weight and mass blending (default grids, 3 elements, kappa 1e6)",
          [(f"{w}, masses {mw}", [f"arlequin.weight={w}", f"arlequin.mass_weight={mw}"]) for w in ("constant", "linear", "cubic") for mw in ("constant", "alpha")])
    table("kappa scaling (default grids)", [("per_volume kappa = 1e6 N/m^4", ["arlequin.kappa_scaling=per_volume"])])
    print("\ncritical dt (s) vs kappa (N/m), linear weight, 3 elements")
    print(f"{'':14s} " + " ".join(f"{k:>9.0e}" for k in (0, 1e4, 1e5, 1e6, 1e7, 1e8)))
    for name in ("free_vibration", "wave_propagation"):
        for mw in ("constant", "alpha"):
            case = load_case(name, [f"arlequin.mass_weight={mw}"])
            model = assemble(case)
            free = free_mask(model, case)
            vals = [critical_dt(model, free, k) for k in (0.0, 1e4, 1e5, 1e6, 1e7, 1e8)]
            print(f"{name[:4]} m={mw:8s} " + " ".join(f"{v:9.3e}" for v in vals) + f"   (dt = {case.time.dt:g})")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
