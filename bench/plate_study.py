"""Measured tables of docs/plate.md: 2D PD and FE models, the plain and the graded-zone junctions.

    python bench/plate_study.py            # every section (about 3 minutes on 2 cores)
    python bench/plate_study.py moduli speeds dt force spectra dirichlet_spectra energy wave balance surface

Prints markdown tables. Every number here is also asserted (reduced where slow) in
tests/solvers/plate/test_pd_plate.py, test_fe_plate.py, test_plate_junction.py, test_plate_wave.py.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

sys.path.insert(0, ".")

from pdfe.reproduction.dispersion import pd_dispersion, q4_lumped_dispersion, travelling_wave_frequency  # noqa: E402
from pdfe.reproduction.plate_dirichlet_spectra import dirichlet_growth, small_plate_case  # noqa: E402
from pdfe.reproduction.plate_experiments import (  # noqa: E402
    PlainSchwarzRun,
    PlateWave,
    build_plain_junction,
    bump_start,
    coupled_plain,
    coupled_zone,
    driven_plain_run,
    gershgorin_time_step,
    max_difference,
    modified_energy,
    plain_effective_operator,
    plate_solver,
    random_start_norms,
    reference_fe,
    reference_pd,
    zone_drive_dofs,
)
from pdfe.reproduction.schwarz_spectra import discrete_growth_rate, growth_rate  # noqa: E402
from pdfe.solvers.couplings.plate_junction import build_zone_junction  # noqa: E402
from pdfe.solvers.integrators.stability import critical_time_step  # noqa: E402
from pdfe.solvers.plate.fe import build_fe_plate  # noqa: E402
from pdfe.solvers.plate.pd import (  # noqa: E402
    build_pd_plate,
    calibration_multiplier,
    lattice_moduli,
    plane_stress_moduli,
)

E, RHO, H = 1e9, 7800.0, 1e-3
CP = math.sqrt(E / (RHO * (1 - 1 / 9)))
CS = math.sqrt(E / (2 * (1 + 1 / 3) * RHO))
DT = 1e-6
TRANSIT = 0.04 / CP


def moduli():
    print("\n### PD long-wave moduli / plane-stress elasticity (nu = 1/3), dx = 1e-3, m = 3.015\n")
    print("| micromodulus | equi-biaxial | uniaxial (C11) | shear (C66) | C11 / 3 C66 |")
    print("|---|---|---|---|---|")
    el = plane_stress_moduli(E)
    for name, kw in (
        ("standard 9E/(pi h delta^3)", {}),
        ("paper eq. 19 (1-2nu)", {"form": "paper"}),
        ("calibrated C11", {"cal": "C11"}),
        ("calibrated isotropic", {"cal": "isotropic"}),
    ):
        g = calibration_multiplier(E, H, 1e-3, 3.015, kw["cal"]) if "cal" in kw else None
        c = lattice_moduli(E, H, 1e-3, form=kw.get("form", "standard"), g=g)
        eb = (c["C11"] + c["C12"]) / (el["C11"] + el["C12"])
        print(
            f"| {name} | {eb:.4f} | {c['C11'] / el['C11']:.4f} | {c['C66'] / el['C66']:.4f} | "
            f"{c['C11'] / (3 * c['C66']):.4f} |"
        )
    print("\nwithout partial areas (beta = 1 inside delta):", end=" ")
    c = lattice_moduli(E, H, 1e-3, partial_areas=False)
    print(f"C11 {c['C11'] / el['C11']:.4f}, C66 {c['C66'] / el['C66']:.4f}")
    print(
        "horizon convergence of C11 (standard):",
        ", ".join(
            f"m = {m}: {lattice_moduli(E, H, 1e-3, m)['C11'] / el['C11']:.4f}"
            for m in (3.015, 4.015, 6.015, 10.015, 20.015)
        ),
    )


def speeds():
    print("\n### Simulated long-wave speeds (travelling wave 0.4 m long on a 400 x 8 torus, dt = 1e-6 s)\n")
    print("| model | c_P (m/s) | c_P / 379.8 - 1 | c_S (m/s) | c_S / 219.3 - 1 |")
    print("|---|---|---|---|---|")
    k = np.array([2 * np.pi / 0.4, 0.0])
    for name, cal in (("PD standard", None), ("PD calibrated C11", "C11"), ("PD calibrated isotropic", "isotropic")):
        p = build_pd_plate(0.4, 0.008, 1e-3, periodic_x=True, periodic_y=True, calibration=cal)
        cp = travelling_wave_frequency(p.x, p.mass, p.stiffness, k, [1, 0], DT, 1200) / k[0]
        cs = travelling_wave_frequency(p.x, p.mass, p.stiffness, k, [0, 1], DT, 1200) / k[0]
        print(f"| {name} | {cp:.2f} | {cp / CP - 1:+.4%} | {cs:.2f} | {cs / CS - 1:+.4%} |")
    f = build_fe_plate(0.4, 0.008, 1e-3, periodic_x=True, periodic_y=True)
    cp = travelling_wave_frequency(f.x, f.mass, f.stiffness, k, [1, 0], DT, 1200, kind="fe") / k[0]
    cs = travelling_wave_frequency(f.x, f.mass, f.stiffness, k, [0, 1], DT, 1200, kind="fe") / k[0]
    print(f"| FE Q4 lumped | {cp:.2f} | {cp / CP - 1:+.4%} | {cs:.2f} | {cs / CS - 1:+.4%} |")
    print(
        "\nLong-wave speeds of the PD lattice by direction (from its moduli; plane-stress values 379.8 / 219.3 m/s):\n"
    )
    print("| micromodulus | P along x | S along x | P along diagonal | S along diagonal |")
    print("|---|---|---|---|---|")
    for name, cal in (("standard", None), ("calibrated C11", "C11"), ("calibrated isotropic", "isotropic")):
        g = None if cal is None else calibration_multiplier(E, H, 1e-3, 3.015, cal)
        c = lattice_moduli(E, H, 1e-3, g=g)
        vals = [
            math.sqrt(c["C11"] / RHO) / CP,
            math.sqrt(c["C66"] / RHO) / CS,
            math.sqrt((c["C11"] + c["C12"] + 2 * c["C66"]) / 2 / RHO) / CP,
            math.sqrt((c["C11"] - c["C12"]) / 2 / RHO) / CS,
        ]
        print(f"| {name} | " + " | ".join(f"{v - 1:+.2%}" for v in vals) + " |")
    print(
        "\nPhase velocity along x and the diagonal from the relations (dx = 1e-3, c / c_long-wave of the same model):\n"
    )
    print(
        "| k dx | PD P (x) | PD S (x) | PD P (diag) | PD S (diag) | FE P (x) | FE S (x) | FE P (diag) | FE S (diag) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for kd in (0.05, 0.2, 0.5, 1.0, 1.5):
        row = []
        for d in (np.array([1.0, 0.0]), np.array([1.0, 1.0]) / math.sqrt(2)):
            kk = kd / 1e-3 * d
            w = pd_dispersion(kk[None], E, RHO, H, 1e-3)[0]
            w0 = pd_dispersion(1e-6 * kk[None], E, RHO, H, 1e-3)[0] / 1e-6
            row.append((w[1] / w0[1], w[0] / w0[0]))
        for d in (np.array([1.0, 0.0]), np.array([1.0, 1.0]) / math.sqrt(2)):
            kk = kd / 1e-3 * d
            w = q4_lumped_dispersion(kk[None], E, RHO, 1e-3)[0]
            w0 = q4_lumped_dispersion(1e-6 * kk[None], E, RHO, 1e-3)[0] / 1e-6
            row.append((w[1] / w0[1], w[0] / w0[0]))
        print(f"| {kd} | " + " | ".join(f"{a:.4f} | {b:.4f}" for a, b in row) + " |")


def dt_table():
    print("\n### Critical time steps, dx = 1e-3 (s)\n")
    print("| model | infinite grid (max over k) | 0.04 x 0.02 plate, x = 0 fixed | Gershgorin bound |")
    print("|---|---|---|---|")
    th = np.linspace(0, np.pi, 161)
    kk = np.stack(np.meshgrid(th, th), -1).reshape(-1, 2) / 1e-3
    f = build_fe_plate(0.04, 0.02, 1e-3, fix_x0=True)
    free = np.ones(f.mass.size, bool)
    free[f.fixed_dofs] = False
    print(
        f"| FE Q4 lumped | {2 / q4_lumped_dispersion(kk, E, RHO, 1e-3).max():.4e} | "
        f"{critical_time_step(f.mass, f.stiffness, free):.4e} | "
        f"{gershgorin_time_step(f.mass, f.stiffness, free):.4e} |"
    )
    for name, cal in (("PD standard", None), ("PD calibrated C11", "C11"), ("PD calibrated isotropic", "isotropic")):
        g = None if cal is None else calibration_multiplier(E, H, 1e-3, 3.015, cal)
        p = build_pd_plate(0.04, 0.02, 1e-3, fix_x0=True, calibration=cal)
        free = np.ones(p.mass.size, bool)
        free[p.fixed_dofs] = False
        print(
            f"| {name} | {2 / pd_dispersion(kk, E, RHO, H, 1e-3, g=g).max():.4e} | "
            f"{critical_time_step(p.mass, p.stiffness, free):.4e} | "
            f"{gershgorin_time_step(p.mass, p.stiffness, free):.4e} |"
        )
    for dxf in (1e-3, 2e-3):
        for L in (0.0, 0.01):
            z = build_zone_junction(length=L, dx_fe=dxf, x_I=0.03 if L else 0.02)
            print(
                f"| zone junction FE {dxf * 1e3:g} mm, l = {L * 1e3:g} mm | | "
                f"{critical_time_step(z.mass, z.stiffness, z.free):.4e} | |"
            )


def force():
    print("\n### Force path f(u) against K u (0.2 x 0.1 m, periodic y, 20 400 nodes)\n")
    p = build_pd_plate(0.2, 0.1, 1e-3, periodic_y=True, fix_x0=True)
    u = np.random.default_rng(0).standard_normal(p.mass.size) * 1e-5
    ku = p.stiffness @ u
    f = p.internal_force(u)
    print(
        f"bonds {p.bonds.n}, max |K u + f(u)| / max |K u| = {np.abs(ku + f).max() / np.abs(ku).max():.2e}, "
        f"bitwise equal: {bool(np.all(ku == -f))}"
    )
    t = time.perf_counter()
    for _ in range(20):
        p.internal_force(u)
    tf = (time.perf_counter() - t) / 20
    t = time.perf_counter()
    for _ in range(20):
        p.stiffness @ u
    tk = (time.perf_counter() - t) / 20
    print(
        f"(wall clock, informative only) f(u): {tf * 1e9 / p.bonds.n:.1f} ns per bond, "
        f"K u: {tk * 1e9 / p.bonds.n:.1f} ns per bond"
    )


def spectra():
    print("\n### Converged coupled operator, small plate 0.04 x 0.02 m, x_I = 0.02 m, PD dx = 1e-3\n")
    print("| junction | edges | FE | dofs | max Im sqrt(lambda) (1/s) | central differences dt = 1e-6 (1/s) |")
    print("|---|---|---|---|---|---|")
    for per in (False, True):
        for dxf in (1e-3, 2e-3):
            j = build_plain_junction(dx_fe=dxf, periodic_y=per)
            A = plain_effective_operator(j)[0]
            lam = np.linalg.eigvals(A)
            print(
                f"| plain DD | {'periodic y' if per else 'free'} | {dxf * 1e3:g} mm | {A.shape[0]} | "
                f"{growth_rate(lam):.1f} | {discrete_growth_rate(lam, DT):.1f} |"
            )
    for dxf in (1e-3, 2e-3):
        for L in (0.0, 0.004):
            z = build_zone_junction(length=L, dx_fe=dxf, x_I=0.025)
            idx = np.flatnonzero(z.free)
            lam = np.linalg.eigvals(z.stiffness[idx][:, idx].toarray() / z.mass[idx, None])
            print(
                f"| zone l = {L * 1e3:g} mm (x_I = 0.025) | free | {dxf * 1e3:g} mm | {idx.size} | "
                f"{growth_rate(lam):.2g} (min Re lambda {lam.real.min():.3e}) | {discrete_growth_rate(lam, DT):.2g} |"
            )
    print("\nTime domain (plain, random start 1e-9 m, norm sqrt(u.M u + dt^2 v.M v), log-linear fit):")
    for dxf, steps, windows in (
        (2e-3, 20000, ((0.01, 0.02),)),
        (1e-3, 160000, ((0.04, 0.08), (0.08, 0.12), (0.12, 0.16))),
    ):
        ts, ln = random_start_norms(build_plain_junction(dx_fe=dxf), DT, steps)
        fits = [np.polyfit(ts[(ts >= a) & (ts < b)], ln[(ts >= a) & (ts < b)], 1)[0] for a, b in windows]
        print(
            f"- FE {dxf * 1e3:g} mm: "
            + ", ".join(f"{a * 1e3:g}-{b * 1e3:g} ms: {g:.1f} 1/s" for (a, b), g in zip(windows, fits))
        )


def energy():
    print("\n### Energy over long runs, small plate, bump start (u_x = 1e-6 exp(-r^2/(3 mm)^2) at (0.03, 0.01) m)\n")
    print(
        "| junction | FE | E(100 transits)/E0 | max abs(E/E0 - 1) to 100 | E(1000 transits)/E0 | "
        "invariant H: max abs(H/H0 - 1) to 1000 |"
    )
    print("|---|---|---|---|---|---|")
    steps = int(math.ceil(1000 * TRANSIT / DT))
    i100 = int(math.ceil(100 * TRANSIT / DT))
    for dxf in (1e-3, 2e-3):
        j = build_plain_junction(dx_fe=dxf)
        r = PlainSchwarzRun(j, DT, u0_fe=bump_start(j.fe.x), u0_pd=bump_start(j.pd.x), dt_critical=math.inf)
        e0 = r.energy()
        dev = 0.0
        for n in range(steps):
            r.step()
            if n < i100:
                dev = max(dev, abs(r.energy() / e0 - 1)) if n % 50 == 0 else dev
            if n == i100 - 1:
                e100 = r.energy() / e0
        print(
            f"| plain DD | {dxf * 1e3:g} mm | {e100:.4g} | {dev:.3g} | {r.energy() / e0:.3g} | (none: not symmetric) |"
        )
        for L in (0.0,):
            z = build_zone_junction(length=L, dx_fe=dxf)
            s = plate_solver(z, DT, name="z", u0=bump_start(z.x))
            h0, e0 = modified_energy(s, DT), s.energies()["total"]
            hd = ed = 0.0
            for n in range(steps):
                s.step()
                s.commit()
                if n % 50 == 0:
                    hd = max(hd, abs(modified_energy(s, DT) / h0 - 1))
                    if n < i100:
                        ed = max(ed, abs(s.energies()["total"] / e0 - 1))
                if n == i100 - 1:
                    e100 = s.energies()["total"] / e0
            print(
                f"| zone l = {L * 1e3:g} | {dxf * 1e3:g} mm | {e100:.6f} | {ed:.3g} | "
                f"{s.energies()['total'] / e0:.6f} | {hd:.2g} |"
            )


def wave():
    print("\n### plate_wave: R (m) at 4.9e-4 s over PD nodes x > x_I + delta, T (m) over FE nodes x < x_I - delta\n")
    print(
        "(plane wave, periodic in y: computed on a 0.01 m period, the same as the 0.1 m one to round-off, "
        "checked below)\n"
    )
    print("| PD dx | FE dx | micromodulus | junction | R (m) | R / A | T (m) |")
    print("|---|---|---|---|---|---|---|")
    for dx, dxfs in ((1e-3, (1e-3, 2e-3)), (5e-4, (5e-4, 1e-3))):
        c = PlateWave(Ly=0.01, dt=DT if dx == 1e-3 else 5e-7)
        delta = c.m * dx

        # the masks are used within this iteration only: the defaults bind this case's c and delta
        def beyond(x, c=c, delta=delta):
            return x[:, 0] > c.x_I + delta + 1e-9

        def left(x, c=c, delta=delta):
            return x[:, 0] < c.x_I - delta - 1e-9

        for cal in (None, "C11"):
            xr, ur = reference_pd(c, dx, calibration=cal)
            for dxf in dxfs:
                xf, uf = reference_fe(c, dxf)
                if cal is None:
                    print(
                        f"| {dx:g} | {dxf:g} | | (full PD vs full FE: T-region difference) "
                        f"| | | {max_difference(xf, uf, xr, ur, dxf, left):.3e} |"
                    )
                _, _, xp, up = (None, None, *coupled_plain(c, dx, dxf, calibration=cal)[2:])
                xfe, ufe = coupled_plain(c, dx, dxf, calibration=cal)[:2]
                R = max_difference(xp, up, xr, ur, dx, beyond)
                T = max_difference(xfe, ufe, xf, uf, dxf, left)
                print(f"| {dx:g} | {dxf:g} | {cal or 'standard'} | plain DD | {R:.3e} | {R / c.A:.2e} | {T:.3e} |")
                for L in (0.0, 0.01, 0.03, 0.06):
                    xz, uz = coupled_zone(c, dx, dxf, L, calibration=cal)
                    R = max_difference(xz, uz, xr, ur, dx, beyond)
                    T = max_difference(xz, uz, xf, uf, dxf, left)
                    print(
                        f"| {dx:g} | {dxf:g} | {cal or 'standard'} | zone l = {L * 1e3:g} mm | {R:.3e} | "
                        f"{R / c.A:.2e} | {T:.3e} |"
                    )
    c = PlateWave()
    xr, ur = reference_pd(c, 1e-3)
    xp, up = coupled_plain(c, 1e-3, 1e-3)[2:]

    def beyond(x):
        return x[:, 0] > c.x_I + c.m * 1e-3 + 1e-9

    print(f"\nfull 0.1 m period, PD 1 mm, FE 1 mm, plain: R = {max_difference(xp, up, xr, ur, 1e-3, beyond):.6e} m")


def balance():
    print("\n### plate_wave energy balance (J per 0.01 m of period), after the drive has stopped\n")
    print("| tau (s) | FE | junction | E(2.4e-4 s) | E(4.9e-4 s) | change |")
    print("|---|---|---|---|---|---|")
    for tau in (2e-5, 1e-5):
        c = PlateWave(Ly=0.01, tau=tau)
        for dxf in (1e-3, 2e-3):
            r = driven_plain_run(build_plain_junction(c.Lx, c.Ly, c.x_I, 1e-3, dxf, periodic_y=True), c)
            es = {}
            for _ in range(490):
                r.step()
                if r.steps in (240, 490):
                    es[r.steps] = r.energy()
            print(
                f"| {tau:g} | {dxf * 1e3:g} mm | plain DD | {es[240]:.6e} | {es[490]:.6e} | "
                f"{es[490] / es[240] - 1:+.3%} |"
            )
            z = build_zone_junction(c.Lx, c.Ly, c.x_I, 0.0, 1e-3, dxf, periodic_y=True)
            dd = zone_drive_dofs(z, c, 1e-3)
            s = plate_solver(z, DT, name="z", drive_dofs=dd)
            es = {}
            for n in range(490):
                s.set_interface("drive", c.drive((n + 1) * DT) * np.ones(dd.size))
                s.step()
                s.commit()
                if s.step_index in (240, 490):
                    es[s.step_index] = (s.energies()["total"], modified_energy(s, DT))
            print(
                f"| {tau:g} | {dxf * 1e3:g} mm | zone l = 0 | {es[240][0]:.6e} | {es[490][0]:.6e} | "
                f"{es[490][0] / es[240][0] - 1:+.3%} (H: {es[490][1] / es[240][1] - 1:+.1e}) |"
            )


def surface():
    print("\n### Surface correction (energy method), uniaxial strain along the free edge y = 0 and across it\n")
    print("| row (y / dx) | e_xx: W / W_bulk, none | corrected | e_yy: none | corrected |")
    print("|---|---|---|---|---|")
    from pdfe.solvers.plate.pd import _nodal_energy_density

    out = {}
    for surf in (False, True):
        p = build_pd_plate(0.03, 0.03, 1e-3, surface=surf)
        for name, eps in (("xx", np.array([[1.0, 0], [0, 0]])), ("yy", np.array([[0, 0], [0, 1.0]]))):
            w = _nodal_energy_density(p.bonds, p.c, p.volume, p.n_nodes, eps)
            wb = 0.5 * lattice_moduli(E, H, 1e-3)["C11"]
            col = np.isclose(p.x[:, 0], 0.015)
            out[(surf, name)] = [float(w[col & np.isclose(p.x[:, 1], r * 1e-3)][0] / wb) for r in range(5)]
    for r in range(5):
        print(
            f"| {r} | {out[(False, 'xx')][r]:.4f} | {out[(True, 'xx')][r]:.4f} | {out[(False, 'yy')][r]:.4f} | "
            f"{out[(True, 'yy')][r]:.4f} |"
        )


def dirichlet_spectra():
    """The layout schwarz.junction = "dirichlet" runs (FE owns x_I), from the product's solvers and maps."""
    print("\n### Dirichlet junction as run (FE owns x_I), small plate 0.04 x 0.02 m, x_I = 0.02 m, PD dx = 1e-3\n")
    print("| edges | FE | dofs | max Im sqrt(lambda) (1/s) | central differences dt = 1e-6 (1/s) |")
    print("|---|---|---|---|---|")
    for per in (False, True):
        for dxf in (1e-3, 2e-3):
            g = dirichlet_growth(small_plate_case(dxf, per), DT)
            edges = "periodic y" if per else "free"
            print(f"| {edges} | {dxf * 1e3:g} mm | {g['dofs']} | {g['growth']:.1f} | {g['growth_dt']:.1f} |")


SECTIONS = {
    "moduli": moduli,
    "speeds": speeds,
    "dt": dt_table,
    "force": force,
    "spectra": spectra,
    "dirichlet_spectra": dirichlet_spectra,
    "energy": energy,
    "wave": wave,
    "balance": balance,
    "surface": surface,
}

if __name__ == "__main__":
    for name in sys.argv[1:] or SECTIONS:
        t = time.perf_counter()
        SECTIONS[name]()
        print(f"\n({name}: {time.perf_counter() - t:.0f} s)")
