"""Numerical experiments on the PD-to-FE junction: energy of a wave packet, transmission of a step
wave, and two diagnostics of the graded transition zone (its Born reflection factor, the patch-test
residual of a stiffness).

Used by ``tests/solvers/couplings/test_transition.py`` and ``bench/transition_study.py``; derivations in
``docs/transition.md``. Every experiment is a free Splice bar (FE on the left, node x = 0 fixed,
PD on the right with a free end, no drive) with a wave started in the PD part travelling left,
integrated by :class:`pdfe.solvers.integrators.central_difference.CentralDifferenceSolver`
(velocity Verlet). SI units.

The energy that velocity Verlet conserves exactly for a symmetric K (no external work) is

    H = 1/2 v^T M v + 1/2 u^T K u - dt^2/8 (K u)^T M^-1 (K u)      (J)

over the free nodes (for one mode: 1/2 v^2 + 1/2 omega^2 q^2 (1 - omega^2 dt^2 / 4), the invariant
of the Verlet map [[a, b], [c, a]], a^2 - b c = 1, which preserves -c q^2 + b v^2). The plain kinetic + strain energy
oscillates by O((omega dt)^2) around it.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from pdfe.cases.loader import load_case
from pdfe.solvers.bar.pd import long_wave_modulus
from pdfe.solvers.couplings.splice import splice_critical_time_step, splice_matrices
from pdfe.solvers.couplings.transition import DEFAULT_PROFILE, profile
from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver


def _fields1d(s) -> dict[str, np.ndarray]:
    """A bar solver's committed fields as 1D arrays (one dof per node)."""
    return {k: v[:, 0] for k, v in s.fields().items()}


def verlet_invariant(mass: np.ndarray, K: sp.spmatrix, u: np.ndarray, v: np.ndarray, dt: float) -> float:
    """H = 1/2 v^T M v + 1/2 u^T K u - dt^2/8 (K u)^T M^-1 (K u) (J) over the nodes given.

    Fixed nodes must be left out (or have u = v = 0 and be dropped from K u by the caller).
    """
    f = K @ u
    return 0.5 * float(np.dot(mass * v, v)) + 0.5 * float(np.dot(u, f)) - 0.125 * dt * dt * float(np.dot(f / mass, f))


def free_bar_case(
    L: float,
    x_interface: float,
    fe_dx: float,
    pd_dx: float,
    dt: float,
    t_end: float,
    transition_length: float = 0.0,
    extra: list[str] | None = None,
):
    """A case for a free Splice bar (A = 1e-6 m^2, case-2 material, no load) of length ``L`` (m)."""
    ov = [
        f"geometry.L={L}",
        "geometry.A=1e-6",
        "loading.u0=0.0",
        f"coupling.x_interface={x_interface}",
        f"fe.dx={fe_dx}",
        f"pd.dx={pd_dx}",
        f"time.dt={dt}",
        f"time.t_end={t_end}",
        "time.snapshot_times=[]",
        "metrics.tip_windows=[]",
        f"pd.transition_length={transition_length}",
    ]
    return load_case("free_vibration", ov + (extra or []))


def _fe_part_invariant(case, lay, mass: np.ndarray, f: dict, dt: float) -> float:
    """Verlet invariant (J) of the FE elements alone (free FE nodes 1..F), once a wave is well inside them."""
    from pdfe.solvers.bar.fe import fe_bar_matrices

    k_fe = fe_bar_matrices(lay.x_fe, case.material.E, case.geometry.A, case.material.rho)[1][1:, 1:]
    idx = np.arange(1, lay.n_fe)
    return verlet_invariant(mass[idx], k_fe, f["u"][idx], f["v"][idx], dt)


def _solver(case, u0: np.ndarray, v0: np.ndarray):
    mass, K, lay = splice_matrices(case)
    free = np.ones(mass.size, dtype=bool)
    free[0] = False
    s = CentralDifferenceSolver(
        kind="splice",
        name="experiment",
        x=lay.x,
        mass=mass,
        stiffness=K,
        dt=case.time.dt,
        fixed=[0],
        u0=u0,
        v0=v0,
        dt_critical=splice_critical_time_step(mass, K, free),
        subdomains={"fe": ("fe", np.arange(lay.n_fe)), "pd": ("pd", np.arange(lay.n_fe, lay.x.size))},
    )
    return s, mass, K, lay


def wave_packet_energy(
    transition_length: float,
    dx: float = 1e-3,
    variant: str = "nonsymmetric",
    dt: float = 1e-6,
    wavelength: float = 0.028,
    sigma: float = 0.03,
    every: int = 1,
) -> dict:
    """A Gaussian wave packet (28 mm carrier, SPEC's wavelength) crossing the junction from PD into FE.

    Bar of 1.5 m, x_I = 0.75 m, packet centred at 1.2 m moving left, 2.2 ms (it ends 0.35 m inside
    the FE part). Returns the maximum relative deviation of the Verlet invariant H over the run
    (sampled every ``every`` steps), the plain-energy deviation for comparison, and the fraction
    of H found in the FE part at the end.
    """
    t_end = 2.2e-3
    case = free_bar_case(1.5, 0.75, dx, dx, dt, t_end, transition_length, [f"splice.variant='{variant}'"])
    mass, K, lay = splice_matrices(case)
    x = lay.x
    c = math.sqrt(long_wave_modulus(case.material.E, case.pd_dx, case.delta) / case.material.rho)
    k = 2 * math.pi / wavelength
    env = np.exp(-0.5 * ((x - 1.2) / sigma) ** 2)
    u0 = 1e-5 * env * np.cos(k * (x - 1.2))
    du = 1e-5 * env * (-k * np.sin(k * (x - 1.2)) - (x - 1.2) / sigma**2 * np.cos(k * (x - 1.2)))
    v0 = 0.99 * c * du  # left-moving: u(x, t) = f(x + v t); 0.99: about PD's phase velocity at 28 mm
    u0[0] = v0[0] = 0.0
    s, mass, K, lay = _solver(case, u0, v0)
    K1 = sp.csr_matrix(K)[1:, 1:]  # free nodes (x = 0 is fixed)
    H, plain = [], []
    for n in range(case.n_steps + 1):
        if n % every == 0:
            f = _fields1d(s)
            H.append(verlet_invariant(mass[1:], K1, f["u"][1:], f["v"][1:], case.time.dt))
            e = s.energies()
            plain.append(e["total"])
        if n < case.n_steps:
            s.step()
            s.commit()
    H, plain = np.array(H), np.array(plain)
    f = _fields1d(s)
    H_fe = _fe_part_invariant(case, lay, mass, f, case.time.dt)
    return {
        "H_max_rel_dev": float(np.max(np.abs(H - H[0])) / abs(H[0])),
        "plain_max_rel_dev": float(np.max(np.abs(plain - plain[0])) / abs(plain[0])),
        "H0": float(H[0]),
        "fe_fraction": float(H_fe / H[0]),
        "steps": case.n_steps,
        "symmetric": bool(abs(K - K.T).max() == 0.0),
    }


def step_wave_transmission(
    transition_length: float,
    fe_dx: float = 1e-3,
    pd_dx: float = 1e-3,
    variant: str = "nonsymmetric",
    U: float = 1e-4,
    width: float = 0.1,
    dt: float = 1e-6,
) -> dict:
    """A smooth step u: 0 -> U (m) of ramp width ``width`` (m) crossing from PD into FE (k -> 0 transmission).

    Bar of 3 m, x_I = 1.5 m, front centred at 2.1 m moving left at PD's long-wave speed
    c_PD = sqrt(E_eff / rho); after 3.35 ms it is 0.6 m inside the FE part. Returns

    * ``T``: the FE plateau behind the front over U (mean over FE nodes 1.10 m .. x_F - 10 mm),
      ``T_spread`` its max - min over those nodes;
    * ``R``: the reflected plateau in PD (mean of u / U - 1 over 1.70 .. 1.95 m);
    * ``energy_ratio``: the Verlet invariant of the FE part at the end over the system's at the start
      (the incident front's energy), i.e. the transmitted energy flux over the incident one;
    * the predictions for an energy-conserving junction (stress continuity, T = 2 Z_PD / (Z_PD + Z_FE),
      Z = A sqrt(E rho)) and for a junction that enforces strain continuity (T = 2 k_PD / (k_PD + k_FE)).
    """
    t_end = round(1.2 / 358.1 / dt) * dt
    case = free_bar_case(3.0, 1.5, fe_dx, pd_dx, dt, t_end, transition_length, [f"splice.variant='{variant}'"])
    mass, K, lay = splice_matrices(case)
    x = lay.x
    E = case.material.E
    e_eff = long_wave_modulus(E, case.pd_dx, case.delta)
    c_pd = math.sqrt(e_eff / case.material.rho)
    xi = (x - 2.1) / width + 0.5
    u0 = U * profile(xi, "smoothstep5")
    t = np.clip(xi, 0, 1)
    v0 = c_pd * U * 30 * t * t * (1 - t) ** 2 / width  # d/dx of smoothstep5 times c: left-moving
    u0[0] = v0[0] = 0.0
    s, mass, K, lay = _solver(case, u0, v0)
    f0 = _fields1d(s)
    H0 = verlet_invariant(mass[1:], sp.csr_matrix(K)[1:, 1:], f0["u"][1:], f0["v"][1:], dt)
    for _ in range(case.n_steps):
        s.step()
        s.commit()
    f = _fields1d(s)
    n_fe = lay.n_fe
    H_fe = _fe_part_invariant(case, lay, mass, f, dt)
    sel = (x[:n_fe] >= 1.10) & (x[:n_fe] <= lay.x_fe[-1] - 0.01)
    plateau = f["u"][:n_fe][sel] / U
    pd_sel = (x >= 1.70) & (x <= 1.95) & (np.arange(x.size) >= n_fe)
    z_pd, z_fe = math.sqrt(e_eff), math.sqrt(E)
    return {
        "T": float(plateau.mean()),
        "T_spread": float(plateau.max() - plateau.min()),
        "R": float((f["u"][pd_sel] / U - 1).mean()),
        "energy_ratio": float(H_fe / H0),
        "T_energy_conserving": 2 * z_pd / (z_pd + z_fe),
        "T_strain_continuity": 2 * z_fe / (z_pd + z_fe),  # k = omega / c, k_PD / k_FE = sqrt(E / E_eff)
        "energy_ratio_strain_continuity": (z_fe / z_pd) * (2 * z_fe / (z_pd + z_fe)) ** 2
        + ((z_fe - z_pd) / (z_pd + z_fe)) ** 2,
        "E_eff_over_E": e_eff / E,
    }


def splice_with_fe_modulus(case, E_fe: float):
    """Splice solver of a driven ``case`` whose FE part (and the zone's FE end) has modulus ``E_fe`` (Pa).

    With E_fe = E_eff the FE lattice and the PD lattice have the same long-wave impedance: the
    experiment that separates the mesh-independent reflection (PD's E_eff != E) from the rest.
    Needs ``pd.transition_length > 0``. Returns a solver like :func:`solvers.couplings.splice.build_splice`.
    """
    from pdfe.solvers.couplings.splice import splice_layout, splice_solver
    from pdfe.solvers.couplings.transition import splice_matrices_with_zone

    lay = splice_layout(case)
    mass, K = splice_matrices_with_zone(case, lay, E_fe=E_fe)
    return splice_solver(case, mass, K, lay, "splice-fe-modulus")


def reflected_amplitude(case, solver) -> float:
    """R (m) of a driven run of ``solver`` on ``case``
    (SPEC: max |u - u_PD,ref| at the metric time right of the zone)."""
    from pdfe.coupling_manager import bar_metrics as M
    from pdfe.coupling_manager.references import reference_result
    from pdfe.coupling_manager.runner import run_monolithic

    res = run_monolithic(case, solver)
    return M.wave_metrics(case, res, reference_result(case, "pd"), None, solver.describe().coupling_zone)[
        "reflected_amplitude_R"
    ]


# -- diagnostics of the zone (tests, bench/transition_study.py, docs/transition.md) -----------------
def born_reflection_factor(length: float, k: float, kind: str = DEFAULT_PROFILE, n: int = 4001) -> float:
    """|F(2 k l)| = |int_0^1 S'(xi) exp(2 i k l xi) d xi|: reflected over sharp-junction amplitude (dimensionless).

    First-order (Born / WKB) estimate for a wave of wavenumber ``k`` (1/m) through a zone of length
    ``length`` (m) whose local impedance follows the profile S between the two lattices': each
    slice d xi reflects S'(xi) d xi of the sharp junction's r, with the phase of its round trip.
    For a C^n profile |F| decays like (2 k l)^-(n+1) (smoothstep5: 120 / (2 k l)^3 at most).
    """
    xi = np.linspace(0.0, 1.0, n)
    h = 1e-6
    lo, hi = np.clip(xi - h, 0, 1), np.clip(xi + h, 0, 1)
    ds = (profile(hi, kind) - profile(lo, kind)) / (hi - lo)
    return float(abs(np.trapezoid(ds * np.exp(2j * k * length * xi), xi)))


def uniform_strain_residual(
    K: sp.spmatrix, x: np.ndarray, free: np.ndarray, E: float, A: float, eps: float = 1e-3
) -> np.ndarray:
    """Force (in units of E A eps) on the ``free`` nodes under u = eps x: the patch-test residual."""
    return (K @ (eps * np.asarray(x, dtype=float)))[free] / (E * A * eps)
