"""Build FE and PD bar solvers for a case: the whole-bar references and the Schwarz subdomains.

The functions ``build_fe`` and ``build_pd`` are registered in the ``pdfe.solvers`` entry-point
group; a third-party package can register its own ``build_<kind>(case, role)`` there.
Roles: ``"reference"`` (the whole bar) or ``"schwarz"`` (its Schwarz subdomain).
"""

from __future__ import annotations

import math

import numpy as np

from cases.schema import Case
from solvers.fe_bar import fe_bar_matrices
from solvers.linear_explicit import Drive, LinearExplicitSolver
from solvers.pd_bar import pd_bar_matrices
from solvers.subdomains import schwarz_layout

ROLES = ("reference", "schwarz")


def fe_lattice(case: Case) -> np.ndarray:
    """FE node coordinates (m) of the whole bar: x_j = j dx_FE, j = 0..N."""
    n = round(case.geometry.L / case.fe.dx)
    return np.arange(n + 1) * (case.geometry.L / n)


def pd_lattice(case: Case) -> np.ndarray:
    """PD real-node coordinates (m) of the whole bar: x_i = i dx_PD, i = 0..N."""
    n = round(case.geometry.L / case.pd.dx)
    return np.arange(n + 1) * (case.geometry.L / n)


def end_drive(case: Case, node: int) -> Drive | None:
    """The prescribed end motion of the case on ``node``, or None."""
    d = case.loading.drive
    if d is None:
        return None
    a, c, w, p = d.amplitude, d.offset, d.omega, d.phase
    return Drive(node=node, u=lambda t: a * math.sin(w * t + p) + c, du=lambda t: a * w * math.cos(w * t + p))


def initial_displacement(case: Case, x: np.ndarray) -> np.ndarray:
    """u(x, 0) = u0 x / L (m) on real nodes; zero left of x = 0."""
    return np.where(x >= 0, case.loading.u0 * x / case.geometry.L, 0.0)


def _check_role(role: str) -> None:
    if role not in ROLES:
        raise ValueError(f"role {role!r} is not valid; valid roles: {', '.join(ROLES)}")


def build_fe(case: Case, role: str = "reference", name: str | None = None, dt: float | None = None) -> LinearExplicitSolver:
    """Lumped-mass FE bar solver for the whole bar or for the Schwarz FE subdomain."""
    _check_role(role)
    xg = fe_lattice(case)
    layers: dict[str, tuple[str, np.ndarray]] = {}
    if role == "reference":
        x = xg
    else:
        lay = schwarz_layout(case)
        x = xg[: lay.fe_n_nodes]
        layers = {"gamma2": ("input", lay.fe_input), "to_pd": ("output", lay.fe_output)}
    m, k = fe_bar_matrices(x, case.material.E, case.geometry.A, case.material.rho)
    at_end = bool(np.isclose(x[-1], case.geometry.L))
    tip = x.size - 1 if at_end else None
    cls = LinearExplicitSolver
    if role == "schwarz" and case.schwarz.fe_integrator == "newmark":
        from solvers.newmark import NewmarkSolver

        cls = NewmarkSolver
    return cls(
        kind="fe",
        name=name or f"fe-{role}",
        x=x,
        mass=m,
        stiffness=k,
        dt=dt or (case.time.dt * (case.schwarz.fe_substeps if role == "schwarz" else 1)),
        fixed=[0],
        layers=layers,
        drive=end_drive(case, x.size - 1) if at_end else None,
        u0=initial_displacement(case, x),
        probes=[tip] if tip is not None else [],
        subdomains={"fe": ("fe", np.arange(x.size))},
    )


def build_pd(case: Case, role: str = "reference", name: str | None = None) -> LinearExplicitSolver:
    """Bond-based PD bar solver (partial volumes, fictitious fixed layer) for the whole bar or its Schwarz subdomain."""
    _check_role(role)
    dx = case.pd_dx
    delta = case.delta
    xg = pd_lattice(case)
    layers: dict[str, tuple[str, np.ndarray]] = {}
    if role == "reference":
        real = xg
    else:
        lay = schwarz_layout(case)
        real = xg[lay.pd_first_node :]
        layers = {"gamma1": ("input", lay.pd_input), "to_fe": ("output", lay.pd_output)}
    n_fict = 0
    if np.isclose(real[0], 0.0):
        reach = math.floor(case.pd.horizon_factor + 0.5 + 1e-12)  # nodes within delta + dx/2: 3 for 3.015
        n_fict = case.pd.fictitious_layers if case.pd.fictitious_layers is not None else reach
    x = np.concatenate([-dx * np.arange(n_fict, 0, -1), real])
    m, k = pd_bar_matrices(x, dx, case.material.E, case.geometry.A, case.material.rho, delta, case.pd.partial_volumes)
    fixed = list(range(n_fict))
    if n_fict and case.pd.fix_x0:
        fixed.append(n_fict)
    layers = {ln: (role_, np.asarray(idx) + n_fict) for ln, (role_, idx) in layers.items()}
    tip = x.size - 1
    cls = LinearExplicitSolver
    if role == "schwarz" and case.schwarz.pd_integrator == "newmark":
        from solvers.newmark import NewmarkSolver

        cls = NewmarkSolver
    return cls(
        kind="pd",
        name=name or f"pd-{role}",
        x=x,
        mass=m,
        stiffness=k,
        dt=case.time.dt,
        fixed=fixed,
        layers=layers,
        drive=end_drive(case, tip),
        u0=initial_displacement(case, x),
        probes=[tip],
        subdomains={"pd": ("pd", np.arange(n_fict, x.size))},
    )
