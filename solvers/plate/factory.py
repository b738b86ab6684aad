"""Build FE and PD plate solvers for a plate case (``dim = 2``): whole-plate references and the
Schwarz subdomains of ``solvers.plate.partition``.

Every solver is a :class:`~pdfe.solvers.integrators.central_difference.CentralDifferenceSolver` on nodes
``[n, 2]`` (m) with interleaved dofs (u_x, u_y per node): the edge x = 0 fixed (PD: with
fictitious fixed columns within the horizon, as on the bar), an edge drive on the u_x dofs
(u_y free), a body-force source as a time-dependent external force. ``solvers.factory``
dispatches here on ``case.dim``; the roles are the bar's.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver
from pdfe.solvers.integrators.lumped import Drive, Load
from pdfe.solvers.plate.fe import build_fe_plate
from pdfe.solvers.plate.fracture_case import crack_segments, edge_tractions, no_fail_nodes, plate_grid
from pdfe.solvers.plate.partition import PlateLayout, plate_layout
from pdfe.solvers.plate.pd import build_pd_plate, dofs_of

#: the layers of the graded junction's partitioned form (quantity "force", on the shared column x_a)
ZONE_IN, ZONE_OUT = "zone_force_in", "zone_force"


def _gauss(amplitude: float, t0: float, tau: float):
    """u(t) = A exp(-((t - t0) / tau)^2) and its derivative (units of A, per s)."""

    def u(t: float) -> float:
        return amplitude * math.exp(-(((t - t0) / tau) ** 2))

    def du(t: float) -> float:
        return -2.0 * (t - t0) / tau**2 * u(t)

    return u, du


def edge_drive(case, x: np.ndarray, depth: float) -> Drive | None:
    """The case's prescribed u_x(t) (m) on the nodes within ``depth`` (m) of x = Lx, or None."""
    d = case.loading.drive
    if d is None:
        return None
    nodes = np.flatnonzero(x[:, 0] >= case.geometry.Lx - depth - 1e-9 * case.geometry.Lx)
    if nodes.size == 0:
        return None
    u, du = _gauss(d.amplitude, d.t0, d.tau)
    return Drive(tuple(int(i) for i in dofs_of(nodes, 2, (0,))), u, du)


def point_source(case, x: np.ndarray, volume: np.ndarray) -> Load | None:
    """The case's body force b_x (N/m^3) times each node's volume (m^3): a force (N) on u_x, or None."""
    s = case.loading.source
    if s is None:
        return None
    r2 = (x[:, 0] - s.xc) ** 2 + (x[:, 1] - s.yc) ** 2
    f = np.zeros(x.shape[0] * 2)
    f[0::2] = s.B * np.exp(-r2 / s.r0**2) * volume
    f[np.abs(f) < 1e-300] = 0.0
    g, _ = _gauss(1.0, s.t0, s.tau)
    return Load(f, g)


def probe_points(case) -> list[tuple[float, float]]:
    """Where a plate solver records u_x and u_y at every commit (m): the source centre (or the
    driven edge's mid-point) and the interface's point at the same height."""
    s = case.loading.source
    y = s.yc if s is not None else 0.5 * case.geometry.Ly
    first = (s.xc, s.yc) if s is not None else (case.geometry.Lx, y)
    return [first, (case.coupling.x_interface, y)]


def _probes(x: np.ndarray, case) -> list[int]:
    """Both dofs of the node at each :func:`probe_points` point this solver holds (within 1e-9 Lx)."""
    out = []
    for target in probe_points(case):
        d = np.hypot(x[:, 0] - target[0], x[:, 1] - target[1])
        i = int(np.argmin(d))
        if d[i] <= 1e-9 * case.geometry.Lx:
            out += [2 * i, 2 * i + 1]
    return out


def _owned(layers: dict, n_nodes: int) -> np.ndarray | None:
    """Per-dof weights: 0 on the input-layer nodes (the other solver owns them), else 1; None without layers."""
    if not layers:
        return None
    w = np.ones(2 * n_nodes)
    for role, nodes, *_ in layers.values():
        if role == "input":
            w[dofs_of(nodes)] = 0.0
    return w


def build_fe_plate_solver(
    case, role: str = "reference", name: str | None = None, layout: PlateLayout | None = None
) -> CentralDifferenceSolver:
    """Plane-stress FE plate (scikit-fem, lumped mass): the whole plate,
    or the FE Schwarz subdomain [0, x_I + n2 dx_FE]."""
    from pdfe.cases.loader import case_digest

    if case.fracture and role == "reference":
        raise ValueError(
            f"case {case.name!r} breaks bonds (material.G0): the FE plate alone cannot model its cracks; "
            "run method 'pd' (the full-PD reference) or 'schwarz'"
        )
    if case.fracture:
        return build_fracture_plate_solver(case, role, name, side="fe")
    if role == "schwarz" and case.schwarz.junction == "graded":
        return graded_side(case, "fe", name)
    g, mat = case.geometry, case.material
    lay = None if role == "reference" else (layout or plate_layout(case))
    length = g.Lx if lay is None else lay.fe_x_end
    p = build_fe_plate(
        length, g.Ly, case.fe.dx, mat.E, mat.rho, g.h, mat.nu, case.fe.element, periodic_y=g.periodic_y, fix_x0=True
    )
    x = p.x
    layers = {} if lay is None else lay.fe_layers(x)
    w = _owned(layers, x.shape[0])
    return CentralDifferenceSolver(
        kind="fe",
        name=name or f"fe-{role}",
        x=x,
        mass=p.mass,
        stiffness=p.stiffness,
        dt=case.time.dt,
        fixed=p.fixed_dofs,
        layers=layers,
        strain_weights=w,
        kinetic_mass=None if w is None else p.mass * w,
        drive=edge_drive(case, x, 0.0) if lay is None else None,
        load=point_source(case, x, p.mass[0::2] / mat.rho),
        probes=_probes(x, case),
        subdomains={"fe": ("fe", np.arange(x.shape[0]))},
        config_digest=case_digest(case),
    )


def build_pd_plate_solver(
    case, role: str = "reference", name: str | None = None, layout: PlateLayout | None = None
) -> CentralDifferenceSolver:
    """Bond-based PD plate: the whole plate (fictitious fixed columns left of x = 0) or the PD
    Schwarz subdomain [x_I - (n1 - 1) dx, Lx]; the drive on the nodes within delta of x = Lx."""
    from pdfe.cases.loader import case_digest

    if case.fracture:
        return build_fracture_plate_solver(case, role, name)
    if role == "schwarz" and case.schwarz.junction == "graded":
        return graded_side(case, "pd", name)
    g, mat, pd = case.geometry, case.material, case.pd
    lay = None if role == "reference" else (layout or plate_layout(case))
    x0 = 0.0 if lay is None else lay.pd_x_start
    p = build_pd_plate(
        g.Lx - x0,
        g.Ly,
        pd.dx,
        mat.E,
        mat.rho,
        g.h,
        pd.horizon_factor,
        periodic_y=g.periodic_y,
        fix_x0=lay is None,
        x0=x0,
        partial_areas=pd.partial_areas,
        surface=pd.surface_correction,
        calibration=None if pd.calibration == "none" else pd.calibration,
        form=pd.micromodulus,
    )
    x = p.x
    real = np.flatnonzero(x[:, 0] > -1e-9 * g.Lx)
    layers = {} if lay is None else lay.pd_layers(x)
    w = _owned(layers, x.shape[0])
    cls, extra = CentralDifferenceSolver, {}
    if pd.force_path == "bonds":  # the bond-law force function (what a nonlinear law needs); K sets dt_crit only
        from pdfe.solvers.integrators.explicit_force import ExplicitForceSolver

        cls, extra = ExplicitForceSolver, {"force": p.internal_force}
    return cls(
        **extra,
        kind="pd",
        name=name or f"pd-{role}",
        x=x,
        mass=p.mass,
        stiffness=p.stiffness,
        dt=case.time.dt,
        fixed=p.fixed_dofs,
        layers=layers,
        strain_weights=w,
        kinetic_mass=None if w is None else p.mass * w,
        drive=edge_drive(case, x, p.delta),
        load=point_source(case, x, np.full(x.shape[0], p.volume)),
        probes=_probes(x, case),
        subdomains={"pd": ("pd", real)},
        config_digest=case_digest(case),
    )


def zone_junction(case, split: str = "column"):
    """The case's graded-zone junction (``solvers.couplings.plate_junction.build_zone_junction``)."""
    from pdfe.solvers.couplings.plate_junction import build_zone_junction
    from pdfe.solvers.plate.fe import plane_stress_D

    g, mat, pd = case.geometry, case.material, case.pd
    return build_zone_junction(
        g.Lx,
        g.Ly,
        case.coupling.x_interface,
        case.coupling.zone_length,
        pd.dx,
        case.fe.dx,
        mat.E,
        mat.rho,
        g.h,
        pd.horizon_factor,
        periodic_y=g.periodic_y,
        fix_x0=True,
        calibration=None if pd.calibration == "none" else pd.calibration,
        D_fe=plane_stress_D(mat.E, mat.nu),
        profile=case.coupling.zone_profile,
        split=split,
    )


def graded_side(case, side: str, name: str | None = None) -> CentralDifferenceSolver:
    """One solver of the graded junction's partitioned form (``solvers.couplings.plate_junction.zone_sides``).

    FE: the coarse mesh up to the column x_a; PD: the fine grid from x_a on (bonds and the zone's
    quads). Both hold the column x_a with its full mass; each step each sends its own internal
    force there (layer ``zone_force``, N) and adds the other's (layer ``zone_force_in``), so
    both integrate the shared nodes bitwise alike. Kinetic energy counts each node's mass once
    (the shared column's on the PD side), strain energy is each side's own part of u.K u / 2.
    """
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.couplings.plate_junction import zone_sides

    z = zone_junction(case)
    k = 0 if side == "fe" else 1
    s = zone_sides(z)[k]
    nodes = (z.fe_nodes, z.pd_nodes)[k]
    x = z.x[nodes]
    own = (z.m_fe, z.m_pd)[k][s.dofs]
    shared = s.shared[0::2] // 2
    load = point_source(case, x, own[0::2] / case.material.rho)
    if (
        load is not None
    ):  # the shared column takes its force from the exchange alone: the source's tail there is dropped
        f = load.force.copy()
        cut = float(np.max(np.abs(f[s.shared]), initial=0.0))
        if cut > 1e-9 * float(np.max(np.abs(f))):
            raise ValueError(
                f"loading.source reaches the graded junction's shared column x = {z.x_a:.6g} m ({cut:.3g} N there): "
                "move loading.source.xc into the PD region or shorten coupling.zone_length"
            )
        f[s.shared] = 0.0
        load = Load(f, load.g)
    return CentralDifferenceSolver(
        kind=side,
        name=name or f"{side}-graded",
        x=x,
        mass=s.mass,
        stiffness=s.stiffness,
        dt=case.time.dt,
        fixed=s.fixed,
        layers={ZONE_IN: ("input", shared, "force"), ZONE_OUT: ("output", shared, "force")},
        drive=edge_drive(case, x, case.delta) if side == "pd" else None,
        load=load,
        kinetic_mass=own,
        probes=_probes(x, case),
        subdomains={side: (side, np.arange(x.shape[0]))},
        coupling_zone=(z.x_a, z.x_I),
        config_digest=case_digest(case),
    )


# -- the breaking PD plate (material.G0): the fracture cases ------------------------------------------------------
def build_fracture_plate_solver(case, role: str = "reference", name: str | None = None, side: str = "pd"):
    """The breaking PD plate (PMB, ``material.G0``) of a fracture case: the whole plate (role
    ``reference``), with its pre-existing cracks, no-fail edges and edge tractions; role ``schwarz``: the
    ``side`` ("fe" or "pd") of the graded fracture junction (:func:`fracture_side`)."""
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.plate.fracture import build_fracture_plate

    if role == "schwarz":
        return fracture_side(case, side, name)
    if case.geometry.fixed_x0:
        raise ValueError(
            "material.G0: the breaking plate takes geometry.fixed_edge = 'none' (every edge free, loaded by tractions)"
        )
    g, mat, pd = case.geometry, case.material, case.pd
    x = plate_grid(case)
    return build_fracture_plate(
        x,
        pd.dx,
        g.h,
        mat.E,
        mat.rho,
        mat.G0,
        pd.horizon_factor,
        notches=crack_segments(case),
        no_fail=no_fail_nodes(case, x),
        tractions=edge_tractions(case),
        dt=case.time.dt,
        partial_areas=pd.partial_areas,
        name=name or f"pd-{role}",
        config_digest=case_digest(case),
    )


_JUNCTIONS: dict[str, object] = {}  # case digest -> its fracture junction (both sides of an in-process run share it)


def fracture_junction(case):
    """The case's graded fracture junction (``solvers.couplings.fracture_junction.build_fracture_junction``),
    built once per case digest in a process (the last two kept)."""
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.couplings.fracture_junction import build_fracture_junction

    key = case_digest(case)
    if key not in _JUNCTIONS:
        while len(_JUNCTIONS) >= 2:
            _JUNCTIONS.pop(next(iter(_JUNCTIONS)))
        _JUNCTIONS[key] = build_fracture_junction(case)
    return _JUNCTIONS[key]


def check_junction_step(case, dt_critical: float) -> None:
    """Refuse a time.dt above the graded fracture junction's critical step ``dt_critical`` (s), saying why and what to
    change (:class:`~pdfe.solvers.integrators.stability.UnstableTimeStepError`)."""
    from pdfe.solvers.integrators.stability import UnstableTimeStepError

    dt, mat = case.time.dt, case.material
    if dt <= dt_critical:
        return
    c_p = math.sqrt(mat.E / (mat.rho * (1.0 - mat.nu**2)))
    raise UnstableTimeStepError(
        f"time.dt = {dt:.4g} s exceeds the critical step {dt_critical:.4g} s of the graded fracture junction at rest "
        f"(coupling.zone_length = {case.coupling.zone_length} m): the zone's fine quads (size pd.dx, critical step "
        f"about pd.dx / c_p = {case.pd.dx / c_p:.3g} s) are stiffer than the PD lattice; shorten coupling.zone_length "
        "(0: the shortest zone, docs/fracture.md) or lower time.dt",
        dt,
        dt_critical,
    )


def fracture_side(case, side: str, name: str | None = None, dt_critical: float | None = None):
    """One solver of the graded fracture junction's partitioned form (``solvers.couplings.fracture_junction``):
    FE (``side="fe"``) a :class:`CentralDifferenceSolver` on the coarse nodes, PD a
    :class:`~pdfe.solvers.plate.zone_fracture.ZoneFractureSolver` on the fine nodes; both hold the coarse column
    x_a (layers ``zone_force`` / ``zone_force_in``, quantity "force"). dt is checked against the critical step of
    the monolithic junction at rest (the coupled scheme is that junction's explicit step), or against
    ``dt_critical`` (s) when given (a moved band: ``solvers.plate.repartition.moved_critical_step``)."""
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.couplings.fracture_junction import fracture_side_of
    from pdfe.solvers.plate.bond_rows import bond_rows
    from pdfe.solvers.plate.pmb import PMBForce, critical_stretch
    from pdfe.solvers.plate.tractions import time_profile
    from pdfe.solvers.plate.zone_fracture import TiedColumnForce, ZoneFractureSolver

    if side not in ("fe", "pd"):
        raise ValueError(f"graded fracture junction side {side!r}; valid: 'fe', 'pd'")
    if case.schwarz.junction != "graded":
        raise ValueError(
            f"case {case.name!r} breaks bonds (material.G0): its Schwarz coupling is the graded fracture junction "
            f"(schwarz.junction = 'graded'), not {case.schwarz.junction!r}"
        )
    j = fracture_junction(case)
    if dt_critical is None:
        dt_critical = j.critical_time_step
    check_junction_step(case, dt_critical)
    s = fracture_side_of(j, side)
    shared = s.shared
    layers = {ZONE_IN: ("input", shared, "force"), ZONE_OUT: ("output", shared, "force")}
    profile = time_profile(j.t_ramp)
    load = Load(s.load, profile) if np.any(s.load) else None
    common = dict(
        kind=side,
        name=name or f"{side}-graded",
        x=j.x[s.nodes],
        mass=s.mass,
        stiffness=s.stiffness,
        dt=case.time.dt,
        dt_critical=dt_critical,
        layers=layers,
        load=load,
        kinetic_mass=s.kinetic_mass,
        coupling_zone=(j.x_a, j.x_I),
        config_digest=case_digest(case),
    )
    if side == "fe":
        return CentralDifferenceSolver(subdomains={"fe": ("fe", np.arange(s.nodes.size))}, **common)
    mat = case.material
    rows = bond_rows(j.bonds, j.pmb_x, j.c, j.volume)
    s0 = critical_stretch(mat.G0, mat.E, case.delta)
    pmb = PMBForce(j.pmb_x, rows, s0)
    tied = TiedColumnForce(j.bonds, j.pmb_x, j.n_tied_left, j.c, j.volume, s0, pmb.backend, n_right=j.n_tied_right)
    nf = j.n_fine
    return ZoneFractureSolver(
        pmb=pmb,
        states=j.states,
        bond_weight=j.bonds.beta * j.volume,
        tie=sp.csr_matrix(j.tie[j.tied_rows][:, dofs_of(s.nodes, 2)]),
        tied=tied,
        column=np.arange(nf, s.nodes.size),
        subdomains={"pd": ("pd", np.arange(nf))},
        **common,
    )
