"""Case builders shared by the plate Arlequin and Splice tests (test_plate_arlequin.py, test_plate_splice.py).

Elastic: the small plate of SPEC "2D" (0.04 x 0.02 m, x = 0 fixed, x_I in the middle), a P-wave transit and a bump
start in PD. Breaking: SPEC's crack-branching plate reduced as tests/coupling_manager/test_coupled_fracture.py's
REDUCED (40 x 16 mm, 4 MPa), for methods arlequin and splice against full PD on the same grid.
"""

import math

import numpy as np
from crack_plates import REDUCED_CRACK

from pdfe.cases import load_case
from pdfe.reproduction.plate_experiments import bump_start, modified_energy, plate_solver

DT = 1e-6
TRANSIT = 0.04 / math.sqrt(1e9 / (7800 * (1 - 1 / 9)))  # one P-wave transit of the small plate (s)

#: the reduced crack plate (tests/crack_plates.py's REDUCED_CRACK, x_I = -10 mm) run to 4 us only
SHORT_CRACK = ["time.t_end=4e-6", "time.snapshot_times=[2e-6,4e-6]"]


def small(*extra, periodic=True, Lx=0.04, Ly=0.02, x_I=0.02):
    """The small plate (periodic in y: plate_wave's drive; else plate_point_source's free edges, no drive)."""
    common = [f"geometry.Lx={Lx}", f"geometry.Ly={Ly}", f"coupling.x_interface={x_I}"]
    if periodic:
        return load_case("plate_wave", common + list(extra))
    src = [f"loading.source.xc={0.75 * Lx}", f"loading.source.yc={0.5 * Ly}", "metrics.edge_exclusion=0.002"]
    return load_case("plate_point_source", common + src + list(extra))


def invariant_drifts(model, name: str, transits: float = 100.0) -> tuple[float, float]:
    """The small plate ``model`` stepped by velocity Verlet at DT from the bump start in PD for ``transits`` P-wave
    transits: the largest relative deviations of its discrete invariant H (``modified_energy``) and of T + U, every
    50 steps."""
    s = plate_solver(model, DT, name=name, u0=bump_start(model.x))
    h0, e0 = modified_energy(s, DT), s.energies()["total"]
    hdev = edev = 0.0
    for n in range(int(math.ceil(transits * TRANSIT / DT))):
        s.step()
        s.commit()
        if n % 50 == 0:
            hdev = max(hdev, abs(modified_energy(s, DT) / h0 - 1))
            edev = max(edev, abs(s.energies()["total"] / e0 - 1))
    return hdev, edev


def reduced_crack(*extra):
    """The reduced crack-branching plate with ``extra`` overrides."""
    return load_case("crack_branching", REDUCED_CRACK + list(extra))


def energy_balance(solver) -> float:
    """(K + U + nominal fracture energy) / W of a breaking solver under constant (step) tractions, W = f_ext . u the
    tractions' work (a constant force), U the intact bonds' and the linear part's (FE, penalty) strain energy."""
    e = solver.energies()
    work = float(solver.f_ext @ solver.fields()["u"].reshape(-1))
    return (e["kinetic"] + e["strain"] + solver.nominal_fracture_energy()) / work


def crack_events(arrays) -> dict:
    """From a fracture run's crack samples: the first sample with a bond broken by the load (s), the first sample
    from which the line behind the tip crosses two or more damaged runs to the end (s), the final broken count."""
    t, runs, broken = arrays["crack_tip_t"], arrays["crack_runs"], arrays["crack_broken_bonds"]
    hit = np.flatnonzero(broken > 0)
    single = np.flatnonzero(runs < 2)
    k = single[-1] + 1 if single.size else 0
    return {
        "initiation": float(t[hit[0]]) if hit.size else math.nan,
        "branching": float(t[k]) if k < t.size else math.nan,
        "broken": float(broken[-1]),
    }


def crack_against_full_pd(method: str):
    """The reduced crack plate by ``method`` (in process): its metrics, its crack events and full PD's (the cached
    PD reference on the same grid, the one the run's comparison metrics use: computed once per session)."""
    import pdfe
    from pdfe.coupling_manager.references import reference_result

    case = reduced_crack()
    r = pdfe.run(case, method)
    return r.metrics, crack_events(r.arrays), crack_events(reference_result(case, "pd")), case


def stop_at_the_zone(method: str, tmp_path, capsys):
    """x_I = -1 mm on the short reduced plate through the CLI with restart files: (exit code, metrics.json, result.npz,
    case); ``pdfe run --resume`` of it is refused (exit 2, naming the status) and the stop's message offers none."""
    import json

    from pdfe.cli import EXIT_BAD_INPUT, main

    out = tmp_path / method
    sets = [a for s in REDUCED_CRACK + SHORT_CRACK + ["coupling.x_interface=-0.001"] for a in ("--set", s)]
    code = main(["run", "crack_branching", "--method", method, *sets, "--checkpoint-every", "10", "--out", str(out)])
    err = capsys.readouterr().err
    assert "--resume" not in err  # no hint to continue: --resume refuses a run the crack stopped
    assert main(["run", "--resume", str(out)]) == EXIT_BAD_INPUT and "damage_at_interface" in capsys.readouterr().err
    return (
        code,
        json.loads((out / "metrics.json").read_text()),
        np.load(out / "result.npz"),
        reduced_crack(*SHORT_CRACK),
    )


def far_forces_and_full_pd(method: str, beyond: float):
    """The breaking ``method`` solver's and full PD's internal forces (N, [n, 2]) at one random displacement field
    (1e-7 m: bonds stretched, none beyond s0) on the PD nodes with x > ``beyond`` (m), matched by position."""
    from pdfe.solvers.registry import build_solver

    case = reduced_crack(*SHORT_CRACK)
    s, full = build_solver(method, case), build_solver("pd", case, "reference")
    rng = np.random.default_rng(7)
    u_full = 1e-7 * rng.standard_normal(full.x.size)
    idx = {tuple(np.round(p / case.pd.dx, 6)): k for k, p in enumerate(full.x)}
    mine = np.array([idx.get(tuple(np.round(p / case.pd.dx, 6)), -1) for p in s.x])
    pd_nodes = np.flatnonzero(mine >= 0)
    u = np.zeros(s.x.size)
    u.reshape(-1, 2)[pd_nodes] = u_full.reshape(-1, 2)[mine[pd_nodes]]
    far = pd_nodes[s.x[pd_nodes, 0] > beyond]
    f, fr = s.pmb_force(u).reshape(-1, 2), full.pmb_force(u_full).reshape(-1, 2)
    return f[far], fr[mine[far]]


def resumed_and_uninterrupted(method: str, first: int = 40, then: int = 40):
    """The breaking ``method`` solver on the reduced crack plate (4 MPa, the crack running from step 35 on) after
    ``first + then`` steps, uninterrupted, and resumed from ``export_state`` at step ``first`` into a fresh solver."""
    from pdfe.solvers.registry import build_solver

    case = reduced_crack()
    a = build_solver(method, case)
    for _ in range(first):
        a.step()
        a.commit()
    b = build_solver(method, case)
    b.import_state(a.export_state())
    for s in (a, b):
        for _ in range(then):
            s.step()
            s.commit()
    return a, b
