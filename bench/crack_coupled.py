"""The crack-branching plate coupled (FE left of the graded fracture junction, PD right) against full PD, one run.

    python bench/crack_coupled.py                           # m = 3: full PD, coupled over ZeroMQ, coupled in process
    python bench/crack_coupled.py --rounds 3                # medians of 3 loop times each (runs interleaved)
    python bench/crack_coupled.py --x-interface -0.005 -0.01 -0.015 -0.02   # the interface study (in process)
    python bench/crack_coupled.py --set time.t_end=2e-5     # any case override
    python bench/crack_coupled.py --png docs/figures/fracture-coupled      # damage of both runs at t_end
    python bench/crack_coupled.py --steps 15                # per-step costs only (chunks of 20 steps, medians)
    python bench/crack_coupled.py --bonds                   # the broken-bond sets of full PD and the coupled run
    python bench/crack_coupled.py --methods pd inproc arlequin splice   # the monolithic Arlequin and Splice too
    python bench/crack_coupled.py --kappa 1e6 5e6 2e7 4e7 1e8           # the breaking Arlequin's penalty study

Prints the load average, the sizes (PD nodes and bonds against the full plate's, FE nodes, the junction's x_a and
critical step), per method the loop time (median and all rounds: ``metrics.loop_seconds``, the time stepping with
the damage samples, without launching and handshake; in-process methods after a warm-up run) and its ratio to
full PD's, then the crack metrics side by
side with the comparison (``plate_metrics.fracture_comparison``) and whether the ZeroMQ and in-process runs are
bitwise equal.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile

import numpy as np

import pdfe
from pdfe.cases import load_case

METHODS = {
    "pd": ("pd", None),
    "zmq": ("schwarz", None),
    "inproc": ("schwarz", {"solvers": "inproc"}),
    "arlequin": ("arlequin", None),
    "splice": ("splice", None),
}
SHOWN = [
    ("crack_initiation_time", 1e6, "us"),
    ("crack_tip_speed", 1.0, "m/s"),
    ("crack_tip_speed_over_cR", 1.0, "-"),
    ("crack_branching_time", 1e6, "us"),
    ("crack_branching_x", 1e3, "mm"),
    ("crack_branch_half_angle", 1.0, "deg"),
    ("crack_tip_x_final", 1e3, "mm"),
    ("crack_spread_final", 1e3, "mm"),
    ("crack_length", 1e3, "mm"),
    ("broken_bonds", 1.0, "-"),
    ("fracture_energy_nominal_over_G0_length", 1.0, "-"),
]
COMPARED = [
    ("crack_tip_difference_max", 1e3, "mm"),
    ("cracked_nodes", 1.0, "-"),
    ("cracked_nodes_pd_reference", 1.0, "-"),
    ("cracked_nodes_differing_share", 1.0, "-"),
    ("cracked_nodes_apart_share", 1.0, "-"),
    ("crack_set_distance_max", 1e3, "mm"),
]


def sizes(case) -> None:
    from pdfe.solvers.plate.factory import fracture_junction, plate_grid

    j = fracture_junction(case)
    n_full = plate_grid(case).shape[0]
    nb_full = _full_bonds(case)
    print(
        f"plate {case.geometry.Lx * 1e3:g} x {case.geometry.Ly * 1e3:g} mm, m = {case.pd.horizon_factor:g}: "
        f"full PD {n_full} nodes, {nb_full} bonds"
    )
    print(
        f"coupled: x_I = {j.x_I * 1e3:g} mm, zone_length = {case.coupling.zone_length * 1e3:g} mm, x_a = "
        f"{j.x_a * 1e3:.3f} mm; PD {j.n_fine} nodes ({j.n_fine / n_full:.1%} of the plate's) + the tied column, "
        f"{j.bonds.n} bonds ({j.bonds.n / nb_full:.1%}); FE {j.n_coarse} nodes (fe.dx = {case.fe.dx * 1e3:.3f} mm, "
        f"{j.split.shape[0]} split on the notch); PD share of the coupled model's nodes "
        f"{j.n_fine / (j.n_fine + j.n_coarse):.1%}; critical step "
        f"{j.critical_time_step:.4g} s (dt = {case.time.dt:.3g} s, {case.time.dt / j.critical_time_step:.1%})"
    )


def monolithic_sizes(case, keys: list[str]) -> None:
    """The breaking Arlequin and Splice plates' sizes and critical steps (docs/fracture.md, section 10)."""
    from pdfe.solvers.integrators.dt_cache import critical_time_step_cached
    from pdfe.solvers.plate.factory import plate_grid

    n_full, nb_full = plate_grid(case).shape[0], _full_bonds(case)
    for k in keys:
        if k == "arlequin":
            from pdfe.solvers.couplings.plate_arlequin_fracture import assemble_fracture

            m = assemble_fracture(case)
            where = f"band [{m.x_lo * 1e3:.3f}, {m.x_hi * 1e3:.3f}] mm, kappa {m.kappa_node:.3g} N/m"
        elif k == "splice":
            from pdfe.solvers.couplings.plate_splice_fracture import assemble_fracture

            m = assemble_fracture(case)
            where = f"x_I = {m.x_I * 1e3:.3f} mm, {m.n_virtual} virtual points"
        else:
            continue
        dt_c = critical_time_step_cached(m.mass, m.tangent(), np.ones(m.mass.size, dtype=bool))
        print(
            f"{k}: {where}; PD {m.n_pd} nodes ({m.n_pd / n_full:.1%}), {m.bonds.n} bonds ({m.bonds.n / nb_full:.1%}); "
            f"FE {m.n_fe} nodes; critical step {dt_c:.4g} s (dt at {case.time.dt / dt_c:.1%})"
        )


def _full_bonds(case) -> int:
    from pdfe.solvers.plate.factory import plate_grid
    from pdfe.solvers.plate.pd import find_bonds

    return find_bonds(plate_grid(case), case.pd.dx, case.delta, None, case.pd.partial_areas).n


def run(case, key: str, out: str | None = None):
    method, transport = METHODS[key]
    return pdfe.run(case, method, transport=transport, out=out, overwrite=out is not None)


def timing(case, rounds: int, keys: list[str]) -> dict:
    """Loop times of ``rounds`` interleaved runs of each method, after a short warm-up run of the in-process ones
    (a process's first run loads the compiled kernels and starts their threads; each ZeroMQ run starts fresh
    solver processes, so its loop time includes that, as ``pdfe run`` does)."""
    warm = case.model_copy(
        update={"time": case.time.model_copy(update={"t_end": 20 * case.time.dt, "snapshot_times": []})}
    )
    for k in keys:
        if k != "zmq":
            run(warm, k)
    loops: dict[str, list[float]] = {k: [] for k in keys}
    last = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for k in keys:
                res = run(case, k, os.path.join(tmp, k) if r == rounds - 1 else None)
                loops[k].append(res.metrics["loop_seconds"])
                last[k] = res
        print(f"\nloop time (s; median of {rounds}, rounds interleaved; load average now {os.getloadavg()[0]:.2f}):")
        ref = statistics.median(loops["pd"]) if "pd" in loops else None
        for k in keys:
            med = statistics.median(loops[k])
            ratio = f"  ratio to full PD {med / ref:.3f}" if ref else ""
            steps = last[k].metrics["steps"]
            print(
                f"  {k:7s} {med:7.2f}  ({', '.join(f'{v:.2f}' for v in loops[k])}; "
                f"{med / steps * 1e3:.2f} ms per step){ratio}"
            )
        if {"zmq", "inproc"} <= set(keys):
            a, b = last["zmq"].arrays, last["inproc"].arrays
            same = set(a) == set(b) and all(np.array_equal(a[n], b[n], equal_nan=True) for n in a)
            print(f"  ZeroMQ and in-process results bitwise equal: {same} ({len(a)} arrays)")
    return last


def step_costs(case, chunks: int, steps: int = 20, monolithic: tuple[str, ...] = ()) -> None:
    """Wall time per step (ms) of full PD (``step`` + ``commit``) and of the coupled pair in process (the direct data
    path's loop, ``exchange_steps`` of both solvers), chunks of ``steps`` steps alternated, medians over ``chunks``:
    the per-step cost without warm-up and less exposed to the other jobs on the machine than whole runs.
    ``monolithic``: methods ("arlequin", "splice") whose single solver is timed alongside, in the same alternation."""
    import time

    from pdfe.coupling_manager.plate_coupling import coincident_pairs
    from pdfe.protocols.transport.peer import exchange_steps, run_pair
    from pdfe.solvers.registry import build_solver

    full = build_solver("pd", case, "reference")
    fe, pd = build_solver("fe", case, "schwarz"), build_solver("pd", case, "schwarz")
    fi, pi = fe.describe(), pd.describe()
    w_fe = coincident_pairs(pi.layer_x("zone_force"), fi.layer_x("zone_force_in"), 1e-9)
    w_pd = coincident_pairs(fi.layer_x("zone_force"), pi.layer_x("zone_force_in"), 1e-9)
    t_full, t_pair, t_pd = [], [], []
    mono = {k: build_solver(k, case) for k in monolithic}
    t_mono: dict[str, list[float]] = {k: [] for k in mono}
    n = 0
    for _ in range(chunks):
        t0 = time.perf_counter()
        for _ in range(steps):
            full.step()
            full.commit()
        t_full.append((time.perf_counter() - t0) / steps)
        for k, sv in mono.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                sv.step()
                sv.commit()
            t_mono[k].append((time.perf_counter() - t0) / steps)
        t0 = time.perf_counter()
        run_pair(
            exchange_steps(fe, "zone_force", "zone_force_in", w_fe, n, steps),
            exchange_steps(pd, "zone_force", "zone_force_in", w_pd, n, steps),
        )
        t_pair.append((time.perf_counter() - t0) / steps)
        n += steps
    for _ in range(chunks):  # the PD side alone (the FE side's force on the column held at its last value)
        t0 = time.perf_counter()
        for _ in range(steps):
            pd.step()
            pd.commit()
        t_pd.append((time.perf_counter() - t0) / steps)
    mf, mp, ms = (statistics.median(t) * 1e3 for t in (t_full, t_pair, t_pd))
    print(
        f"\nper step (ms; median of {chunks} chunks of {steps} steps, load average {os.getloadavg()[0]:.2f}): "
        f"full PD {mf:.2f}, coupled pair in process {mp:.2f} (ratio {mp / mf:.3f}), its PD side alone {ms:.2f} "
        f"(ratio {ms / mf:.3f}); bonds {pd.rows.n_bonds} / {full.rows.n_bonds} = "
        f"{pd.rows.n_bonds / full.rows.n_bonds:.3f}"
    )
    for k, sv in mono.items():
        mk = statistics.median(t_mono[k]) * 1e3
        print(f"  {k}: {mk:.2f} ms per step (ratio to full PD {mk / mf:.3f}); bonds {sv.rows.n_bonds}")


def side_by_side(results: dict) -> None:
    keys = list(results)
    print("\n" + f"{'metric':42s}" + "".join(f"{k:>14s}" for k in keys))
    for name, scale, unit in SHOWN:
        row = [results[k].metrics.get(name, float("nan")) * scale for k in keys]
        print(f"{name + ' (' + unit + ')':42s}" + "".join(f"{v:14.4g}" for v in row))
    for k in keys:
        if k != "pd":
            m = results[k].metrics
            shown = ", ".join(f"{n} {m.get(n, float('nan')) * s:.4g} {u}" for n, s, u in COMPARED)
            print(f"{k} against full PD: {shown}")


def plots(results: dict, case, stem: str) -> None:
    """Damage at t_end on the PD grid, full PD above, the coupled run below (its FE part grey)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g, dx = case.geometry, case.pd.dx
    nx, ny = int(round(g.Lx / dx)), int(round(g.Ly / dx))
    keys = [k for k in ("pd", "zmq", "inproc") if k in results][:2]
    fig, axes = plt.subplots(len(keys), 1, figsize=(7, 3.0 * len(keys)))
    for ax, k in zip(np.atleast_1d(axes), keys):
        a = results[k].arrays
        x, phi = a["x_pd"], a["damage_pd"][-1]
        img = np.full((ny, nx), np.nan)
        i = np.rint((x[:, 0] - g.x0) / dx - 0.5).astype(int)
        jj = np.rint((x[:, 1] - g.y0) / dx - 0.5).astype(int)
        img[jj, i] = phi
        ext = [g.x0 * 1e3, (g.x0 + g.Lx) * 1e3, g.y0 * 1e3, (g.y0 + g.Ly) * 1e3]
        cmap = matplotlib.colormaps["viridis"].copy()
        cmap.set_bad("0.8")
        ax.imshow(img, origin="lower", extent=ext, cmap=cmap, vmin=0, vmax=0.5, interpolation="nearest")
        what = "full PD" if k == "pd" else "coupled (FE grey, PD from x_a)"
        ax.set_title(f"{what}, damage at {case.time.t_end * 1e6:.0f} us")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    fig.tight_layout()
    out = f"{stem}.png"
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"wrote {out}")


def kappa_study(case_args: list[str], kappas: list[float]) -> None:
    """The breaking Arlequin plate at each penalty ``kappas`` (N/m per coupled PD point) against full PD: the crack
    targets and the blend's critical step (a kappa above the stable one is refused: its message is shown)."""
    base = load_case("crack_branching", case_args)
    ref = run(base, "pd").metrics
    print(
        f"\nArlequin kappa study (full PD branches at {ref['crack_branching_time'] * 1e6:.2f} us, x = "
        f"{ref['crack_branching_x'] * 1e3:.2f} mm, {ref['broken_bonds']:.0f} bonds broken):"
    )
    print(
        f"{'kappa N/m':>10s} {'status':>12s} {'dt_crit ns':>10s} {'tip diff mm':>11s} {'branch us':>9s} "
        f"{'branch x mm':>11s} {'bonds':>6s} {'apart':>6s} {'differ':>6s} {'E/(G0 h l)':>10s}"
    )
    from pdfe.solvers.couplings.plate_arlequin_fracture import assemble_fracture
    from pdfe.solvers.integrators.dt_cache import critical_time_step_cached

    nan = float("nan")
    model = assemble_fracture(base)
    free = np.ones(model.mass.size, dtype=bool)
    for k in kappas:
        case = load_case("crack_branching", case_args + [f"arlequin.kappa={k}"])
        dt_c = critical_time_step_cached(model.mass, model.tangent(k), free)
        try:
            m = run(case, "arlequin").metrics
        except pdfe.RunFailed as err:
            m = err.result.metrics
        except Exception as err:  # noqa: BLE001 - a refused kappa: its message is the result
            print(f"{k:10.3g} refused (dt_crit {dt_c * 1e9:.2f} ns): {err}")
            continue
        print(
            f"{k:10.3g} {m['status']:>12s} {dt_c * 1e9:10.2f} "
            f"{m.get('crack_tip_difference_max', nan) * 1e3:11.3f} {m.get('crack_branching_time', nan) * 1e6:9.2f} "
            f"{m.get('crack_branching_x', nan) * 1e3:11.2f} {m.get('broken_bonds', nan):6.0f} "
            f"{m.get('cracked_nodes_apart_share', nan):6.3f} {m.get('cracked_nodes_differing_share', nan):6.3f} "
            f"{m.get('fracture_energy_nominal_over_G0_length', nan):10.3f}"
        )


def study(case_args: list[str], positions: list[float]) -> None:
    base = load_case("crack_branching", case_args)
    ref = run(base, "pd")
    print(
        f"\ninterface study (coupled in process against full PD; full PD branches at "
        f"{ref.metrics['crack_branching_time'] * 1e6:.2f} us, x = {ref.metrics['crack_branching_x'] * 1e3:.2f} mm):"
    )
    print(
        f"{'x_I (mm)':>9s} {'x_a (mm)':>9s} {'PD nodes':>9s} {'status':>20s} {'loop s':>7s} {'tip diff mm':>11s} "
        f"{'branch us':>9s} {'branch x mm':>11s} {'apart':>6s} {'differ':>6s}"
    )
    from pdfe.solvers.plate.factory import fracture_junction, plate_grid

    n_full = plate_grid(base).shape[0]
    nan = float("nan")
    for x_i in positions:
        case = load_case("crack_branching", case_args + [f"coupling.x_interface={x_i}"])
        j = fracture_junction(case)
        try:
            m = run(case, "inproc").metrics
        except pdfe.RunFailed as err:
            m = err.result.metrics
        cols = [
            f"{x_i * 1e3:9.1f}",
            f"{j.x_a * 1e3:9.2f}",
            f"{j.n_fine / n_full:9.1%}",
            f"{m['status']:>20s}",
            f"{m['loop_seconds']:7.2f}",
            f"{m.get('crack_tip_difference_max', nan) * 1e3:11.3f}",
            f"{m.get('crack_branching_time', nan) * 1e6:9.2f}",
            f"{m.get('crack_branching_x', nan) * 1e3:11.2f}",
            f"{m.get('cracked_nodes_apart_share', nan):6.3f}",
            f"{m.get('cracked_nodes_differing_share', nan):6.3f}",
        ]
        print(" ".join(cols))


def _broken_bonds(solver, x: np.ndarray, case) -> set[tuple[int, ...]]:
    """The bonds ``solver``'s load has broken (the pre-notch's left out: the same in both runs), each as the sorted
    pair of its ends' grid indices
    (round((x - origin) / dx - 1/2) per axis: the cell-centred lattice's), over bonds with both ends beyond the
    coupling zone (x > x_I + delta)."""
    rows = solver.rows
    i, j = rows.i(), rows.j
    broken = solver.broken() & ~solver.notched_mask
    beyond = case.coupling.x_interface + case.delta
    keep = broken & (x[i, 0] > beyond) & (x[j, 0] > beyond)
    ij = np.rint((x - np.asarray(case.geometry.origin)) / case.pd.dx - 0.5).astype(np.int64)
    a, b = ij[i[keep]], ij[j[keep]]
    ka, kb = [tuple(r) for r in a], [tuple(r) for r in b]
    return {(*min(p, q), *max(p, q)) for p, q in zip(ka, kb)}


def bond_sets(case) -> None:
    """Full PD and the coupled run in process, then the bonds broken in one run and not the other (both ends beyond
    x_I + delta, matched by their ends' lattice indices: the coupled PD side is the full lattice right of x_a)."""
    from pdfe.coupling_manager.runner import run_solver
    from pdfe.solvers.couplings.fracture_junction import build_fracture_junction
    from pdfe.solvers.registry import build_solver

    full = build_solver("pd", case, "reference")
    outcome = run_solver(case, full, "pd")
    fe, pd = build_solver("fe", case, "schwarz"), build_solver("pd", case, "schwarz")
    res = pdfe.run(case, "schwarz", fe=fe, pd=pd, transport={"solvers": "inproc"})
    a = _broken_bonds(full, np.asarray(full.x).reshape(-1, 2), case)
    b = _broken_bonds(pd, build_fracture_junction(case).pmb_x, case)
    union, sym = len(a | b), len(a ^ b)
    print(
        f"\nbonds broken by the load beyond x_I + delta ({outcome.status} / {res.status}): "
        f"full PD {len(a)}, coupled {len(b)}, "
        f"in both {len(a & b)}, in one run only {sym}"
        + (f" = {sym / union:.1%} of the union" if union else " (none broken yet in either run)")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=1, help="runs of each method (the median loop time is shown)")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="a case override (repeatable)")
    ap.add_argument("--x-interface", type=float, nargs="+", default=None, help="the interface study's x_I values (m)")
    ap.add_argument("--png", default=None, help="path stem of a damage plot of full PD and the coupled run")
    ap.add_argument("--steps", type=int, default=0, metavar="CHUNKS", help="per-step costs over this many chunks only")
    ap.add_argument("--bonds", action="store_true", help="compare the broken-bond sets (in process) only")
    ap.add_argument("--kappa", type=float, nargs="+", default=None, help="the breaking Arlequin's kappa study (N/m)")
    args = ap.parse_args()
    numba = __import__("importlib").util.find_spec("numba") is not None
    threads = __import__("numba").config.NUMBA_NUM_THREADS if numba else "no numba"
    print(f"load average: {os.getloadavg()[0]:.2f}; numba threads: {threads}; cores: {os.cpu_count()}")
    case = load_case("crack_branching", args.overrides)
    sizes(case)
    monolithic_sizes(case, args.methods)
    if args.x_interface:
        study(args.overrides, args.x_interface)
        return
    if args.kappa:
        kappa_study(args.overrides, args.kappa)
        return
    if args.steps:
        step_costs(case, args.steps, monolithic=tuple(k for k in args.methods if k in ("arlequin", "splice")))
        return
    if args.bonds:
        bond_sets(case)
        return
    results = timing(case, args.rounds, args.methods)
    side_by_side(results)
    if args.png:
        plots(results, case, args.png)


if __name__ == "__main__":
    main()
