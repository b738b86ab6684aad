"""Penalty Arlequin coupling of an FE plate (left) and a PD plate (right) as one explicit solver.

The bar's model (``solvers.couplings.arlequin``, derivation in ``docs/arlequin.md``) carried to a plate
whose interface is the line x = x_I; alpha depends on x alone, so every weight is the bar's integral
along x. Layout as in ``solvers.plate.pd``: nodes [n, dim] (m), interleaved dofs, SI units.

* Overlap band Omega_o = [x_lo, x_hi] x [0, Ly]: ``arlequin.overlap_elements`` whole FE columns centred
  on x_I to within half an element (the bar's rule).
* FE part: the scikit-fem mesh on [0, x_hi] (x = 0 fixed), element stiffness weighted by the mean of
  alpha over the element's x-extent (exact energy for linear fields), nodal masses rho h int alpha N_j dA
  (row-sum lumping; N_j = phi(x) psi(y) factorises, so the weight is the bar's column weight).
* PD part: every lattice node whose cell reaches into Omega_o, up to x = Lx; a bond's weight is the
  mean of 1 - alpha over its x-extent (1 - alpha(x_i) for a bond along y), a node's mass weight the
  mean of 1 - alpha over its cell's x-extent.
* Penalty: every PD node with x <= x_hi is tied to the FE field at its position by a spring kappa_n
  (N/m) per component: z = u_PD - N u_FE with N the FE shape functions there (scikit-fem ``probes``).

    M a = -K u + f,  K = blockdiag(K_FE^alpha, K_PD^(1 - alpha)) + kappa_n B^T B,  B = [-N, S]

K is symmetric: the spectrum of M^-1 K is real and central differences conserve the discrete energy.
``arlequin.mass_weight = "constant"`` blends the masses with 1/2 inside the overlap (the bar's
default and why: a light PD node under a full penalty spring sets a tiny critical step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.couplings.alpha import _INNER, WEIGHTS, _fe_masses, alpha_moments
from pdfe.solvers.integrators.dt_cache import critical_time_step_cached
from pdfe.solvers.integrators.stability import UnstableTimeStepError
from pdfe.solvers.plate.fe import FEPlate, build_fe_plate
from pdfe.solvers.plate.pd import (
    PlateBonds,
    calibration_multiplier,
    dofs_of,
    find_bonds,
    micromodulus,
    square_grid,
    stiffness_matrix,
)


def alpha_at(kind: str, x: np.ndarray, x_lo: float, x_hi: float) -> np.ndarray:
    """alpha(x) (-): 1 left of the overlap, 0 right of it, the ``kind`` profile inside."""
    s = np.clip((np.asarray(x, dtype=float) - x_lo) / (x_hi - x_lo), 0.0, 1.0)
    inner = _INNER[kind](s)
    return np.where(np.asarray(x) <= x_lo, 1.0, np.where(np.asarray(x) >= x_hi, 0.0, inner))


def mean_alpha(kind: str, a: np.ndarray, b: np.ndarray, x_lo: float, x_hi: float) -> np.ndarray:
    """Mean of alpha over [min(a, b), max(a, b)] (m); alpha(a) where the interval is a point."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    width = hi - lo
    point = width <= 1e-12 * max(x_hi - x_lo, 1e-300)
    m0, _ = alpha_moments(kind, lo, np.where(point, lo, hi), x_lo, x_hi)
    return np.where(point, alpha_at(kind, lo, x_lo, x_hi), m0 / np.where(point, 1.0, width))


def column_weights(kind: str, xs: np.ndarray, x_lo: float, x_hi: float) -> np.ndarray:
    """int alpha phi_j dx / int phi_j dx for the hat functions phi_j of the columns ``xs`` (m): the lumped-mass
    weight of every node of column j (the bar's weighted row-sum lumping)."""
    w = _fe_masses(kind, xs, x_lo, x_hi, 1.0, 1.0)
    h = np.diff(xs)
    full = np.zeros(xs.size)
    full[:-1] += 0.5 * h
    full[1:] += 0.5 * h
    return w / full


@dataclass(frozen=True)
class PlateArlequinModel:
    """The assembled blended plate. Global nodes: the FE nodes, then the PD nodes; dofs interleaved.

    Units: x (m), mass (kg per dof), stiffnesses (N/m), kappa_node (N/m), volumes (m^3 per node).
    """

    x: np.ndarray
    n_fe: int
    x_lo: float
    x_hi: float
    fe: FEPlate
    bonds: PlateBonds  # PD bonds (indices into the PD nodes), g = calibration x bond weight
    bond_weight: np.ndarray
    coupled: np.ndarray  # PD node indices (local) carrying a penalty spring
    N: sp.csr_matrix  # [2 n_coupled, 2 n_fe] FE interpolation at the coupled PD points
    kappa_node: float
    mass: np.ndarray
    k_models: sp.csr_matrix  # weighted FE and PD blocks (no penalty)
    k_penalty_unit: sp.csr_matrix  # B^T B (-); K = k_models + kappa_node * this
    fixed_dofs: np.ndarray
    volume: np.ndarray  # per node: the energy-weighted volume a body force acts on (m^3)

    @property
    def dim(self) -> int:
        return self.x.shape[1]

    @property
    def fe_nodes(self) -> np.ndarray:
        return np.arange(self.n_fe)

    @property
    def pd_nodes(self) -> np.ndarray:
        return np.arange(self.n_fe, self.x.shape[0])

    @property
    def stiffness(self) -> sp.csr_matrix:
        return sp.csr_matrix(self.k_models + self.kappa_node * self.k_penalty_unit)


def overlap_band(case) -> tuple[float, float]:
    """The overlap's ends x_lo, x_hi (m): ``arlequin.overlap_elements`` FE columns centred on x_I to within
    half an element, with room for FE left of it and for the PD part right of x = 0."""
    cfg, g = case.arlequin_cfg, case.geometry
    h, n_el = case.fe.dx, cfg.overlap_elements
    e0 = int(round(case.coupling.x_interface / h - 0.5 * n_el))
    x_lo, x_hi = e0 * h, (e0 + n_el) * h
    if e0 < 2 or x_hi > g.Lx - 2 * case.delta - case.pd.dx:
        raise ValueError(
            f"arlequin.overlap_elements = {n_el} elements of fe.dx = {h:.6g} m around coupling.x_interface = "
            f"{case.coupling.x_interface} m gives the overlap [{x_lo:.6g}, {x_hi:.6g}] m, which leaves no room for "
            f"two FE columns left of it or for the PD part right of it inside (0, Lx = {g.Lx}) m"
        )
    return x_lo, x_hi


def kappa_per_node(case) -> float:
    """Penalty stiffness (N/m) per coupled PD point and component: ``kappa`` (``"nodal"``) or ``kappa h dx^2``
    (``"per_volume"``, kappa in N/m^4 times the PD cell volume)."""
    cfg = case.arlequin_cfg
    if cfg.kappa_scaling == "nodal":
        return float(cfg.kappa)
    return float(cfg.kappa) * case.geometry.h * case.pd.dx**2


def assemble(case, kappa_node: float | None = None) -> PlateArlequinModel:
    """Assemble the blended mass (kg) and stiffness (N/m) of a plate case (vectorised, sparse)."""
    cfg, g, mat, pd = case.arlequin_cfg, case.geometry, case.material, case.pd
    if cfg.weight not in WEIGHTS:
        raise ValueError(f"arlequin.weight = {cfg.weight!r} is not valid; valid: {', '.join(WEIGHTS)}")
    if pd.surface_correction:
        raise ValueError("pd.surface_correction is not offered with method arlequin (the PD part's edges are blended)")
    x_lo, x_hi = overlap_band(case)
    kind, mkind = cfg.weight, ("constant" if cfg.mass_weight == "constant" else cfg.weight)
    h_fe, dx, h = case.fe.dx, pd.dx, g.h
    tol = 1e-9 * dx

    # FE part on [0, x_hi]: element weights by column, mass weights by column
    n_col = int(round(x_hi / h_fe))
    xs = np.arange(n_col + 1) * h_fe
    col_alpha = mean_alpha(kind, xs[:-1], xs[1:], x_lo, x_hi)

    def element_weight(xc: np.ndarray) -> np.ndarray:
        return col_alpha[np.clip(np.floor(xc / h_fe).astype(np.int64), 0, n_col - 1)]

    fe = build_fe_plate(
        x_hi,
        g.Ly,
        h_fe,
        mat.E,
        mat.rho,
        h,
        mat.nu,
        case.fe.element,
        periodic_y=g.periodic_y,
        fix_x0=True,
        column_weight=element_weight,
        xs=xs,
    )
    col = np.rint(fe.x[:, 0] / h_fe).astype(np.int64)
    w_mass_fe = np.maximum(column_weights(mkind, xs, x_lo, x_hi), cfg.alpha_min)[col]
    w_load_fe = column_weights(kind, xs, x_lo, x_hi)[col]
    m_fe_full = fe.mass[0::2]
    n_fe = fe.x.shape[0]

    # PD part: lattice columns whose cell reaches into the overlap, up to Lx
    i0 = int(math.floor((x_lo - 0.5 * dx + tol) / dx)) + 1  # first column whose cell reaches past x_lo
    nx = int(round(g.Lx / dx)) - i0 + 1
    ny = int(round(g.Ly / dx)) + (0 if g.periodic_y else 1)
    xp = square_grid(nx, ny, dx, i0 * dx, 0.0)
    if xp[0, 0] - case.delta <= tol:
        raise ValueError("the Arlequin PD part reaches x = 0: move coupling.x_interface right or shrink the overlap")
    delta = case.delta
    bonds = find_bonds(xp, dx, delta, (None, g.Ly if g.periodic_y else None), pd.partial_areas)
    w_b = 1.0 - mean_alpha(kind, xp[bonds.i, 0], xp[bonds.i, 0] + bonds.xi[:, 0], x_lo, x_hi)
    keep = w_b > 0
    bonds, w_b = bonds.subset(keep), w_b[keep]
    gb = w_b.copy()
    if pd.calibration != "none":
        gb = gb * calibration_multiplier(mat.E, h, dx, pd.horizon_factor, pd.calibration, pd.partial_areas)(bonds.e)
    bonds = bonds.with_g(gb)
    V = h * dx * dx
    n_pd = xp.shape[0]
    k_pd = stiffness_matrix(bonds, micromodulus(mat.E, h, delta, pd.micromodulus), V, n_pd)
    xa = xp[:, 0]
    w_mass_pd = np.maximum(1.0 - mean_alpha(mkind, xa - 0.5 * dx, xa + 0.5 * dx, x_lo, x_hi), cfg.alpha_min)
    w_load_pd = 1.0 - mean_alpha(kind, xa - 0.5 * dx, xa + 0.5 * dx, x_lo, x_hi)

    # penalty: z = u_PD(coupled) - N u_FE, every component
    coupled = np.flatnonzero(xa <= x_hi + tol)
    pts = xp[coupled].copy()
    pts[:, 0] = np.minimum(pts[:, 0], x_hi)
    N = fe.interpolation(pts)
    dim = xp.shape[1]
    cd = dofs_of(coupled, dim)
    S = sp.csr_matrix((np.ones(cd.size), (np.arange(cd.size), cd)), shape=(cd.size, dim * n_pd))
    B = sp.csr_matrix(sp.hstack([-N, S]))
    k_pen = sp.csr_matrix(B.T @ B)

    x = np.vstack([fe.x, xp])
    mass = np.concatenate(
        [fe.mass * np.repeat(w_mass_fe, dim), np.full(dim * n_pd, mat.rho * V) * np.repeat(w_mass_pd, dim)]
    )
    k_models = sp.csr_matrix(sp.block_diag([fe.stiffness, k_pd], format="csr"))
    volume = np.concatenate([m_fe_full / mat.rho * w_load_fe, V * w_load_pd])
    kn = kappa_per_node(case) if kappa_node is None else float(kappa_node)
    return PlateArlequinModel(
        x, n_fe, x_lo, x_hi, fe, bonds, w_b, coupled, N, kn, mass, k_models, k_pen, fe.fixed_dofs, volume
    )


def free_dofs(model: PlateArlequinModel, drive_dofs) -> np.ndarray:
    """Mask of the dofs that move: all but the fixed edge x = 0 and the driven dofs."""
    free = np.ones(model.mass.size, dtype=bool)
    free[model.fixed_dofs] = False
    if drive_dofs is not None:
        free[np.asarray(drive_dofs, dtype=np.int64)] = False
    return free


def critical_dt(model: PlateArlequinModel, free: np.ndarray, kappa_node: float | None = None) -> float:
    """Critical time step (s) of central differences, 2 / omega_max of M^-1 K (penalty included)."""
    kn = model.kappa_node if kappa_node is None else kappa_node
    return critical_time_step_cached(model.mass, sp.csr_matrix(model.k_models + kn * model.k_penalty_unit), free)


def largest_stable_kappa(model: PlateArlequinModel, free: np.ndarray, dt: float, tries: int = 6) -> float:
    """A stable penalty stiffness per coupled point (N/m) close to the largest one for the step ``dt`` (s): from
    dt_crit ~ kappa^-1/2 (the penalty's regime), kappa <- 0.98 kappa (dt_crit / dt)^2 until dt_crit >= dt (one
    to three eigen-solves on a plate, where the bar bisects); 0 when even the unpenalised blend is unstable."""
    if critical_dt(model, free, 0.0) < dt:
        return 0.0
    k = model.kappa_node
    for _ in range(tries):
        d = critical_dt(model, free, k)
        if d >= dt:
            return k
        k *= 0.98 * (d / dt) ** 2
    return 0.0


def build_plate_arlequin(case, role: str = "reference"):
    """The penalty-Arlequin FE|PD plate solver of ``case`` (kind ``arlequin``, dim = 2): x = 0 fixed, the drive
    on the PD nodes within delta of x = Lx, the source on the blended volumes; coupling zone (x_lo, x_hi) (m).

    Refuses (UnstableTimeStepError) a kappa for which time.dt exceeds the critical step, naming the largest
    stable kappa and the largest stable dt.
    """
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver
    from pdfe.solvers.plate.factory import _probes, edge_drive, point_source

    if case.fracture:
        raise ValueError(
            f"case {case.name!r} breaks bonds (material.G0): its arlequin plate is "
            "solvers.couplings.plate_arlequin_fracture "
            "(build it with build_solver('arlequin', case))"
        )
    model = assemble(case)
    x = model.x
    drive = edge_drive(case, x, case.delta)
    free = free_dofs(model, None if drive is None else drive.dofs)
    dt = case.time.dt
    dt_c = critical_dt(model, free)
    cfg = case.arlequin_cfg
    if dt > dt_c:
        k_max = largest_stable_kappa(model, free, dt)
        scale = model.kappa_node / cfg.kappa
        hint = (
            f"the largest stable arlequin.kappa for dt = {dt:.6g} s is about {k_max / scale:.3g} "
            f"({cfg.kappa_scaling} scaling; {k_max:.3g} N/m per coupled PD point)"
            if k_max > 0
            else f"no kappa is stable: the blend without penalty has dt_crit = {critical_dt(model, free, 0.0):.6g} s"
        )
        raise UnstableTimeStepError(
            f"arlequin plate: time.dt = {dt:.6g} s exceeds the critical time step {dt_c:.6g} s of the blend with "
            f"arlequin.kappa = {cfg.kappa:.4g} ({model.kappa_node:.4g} N/m per coupled PD point); choose "
            f"time.dt <= {dt_c:.6g} s, or lower kappa: {hint}",
            dt,
            dt_c,
        )
    return CentralDifferenceSolver(
        kind="arlequin",
        name="arlequin",
        x=x,
        mass=model.mass,
        stiffness=model.stiffness,
        dt=dt,
        fixed=model.fixed_dofs,
        drive=drive,
        load=point_source(case, x, model.volume),
        probes=_probes(x, case),
        subdomains={"fe": ("fe", model.fe_nodes), "pd": ("pd", model.pd_nodes)},
        dt_critical=dt_c,
        coupling_zone=(model.x_lo, model.x_hi),
        config_digest=case_digest(case),
    )
