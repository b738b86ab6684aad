"""Penalty Arlequin coupling of the FE bar (left) and the PD bar (right) as one explicit solver.

Derivation, scaling and the meaning of kappa: ``docs/arlequin.md``. In short, with the overlap
Omega_o = [x_lo, x_hi] (a whole number of FE elements, centred on x_I to within half an
element), the weight alpha(x) (1 left of Omega_o, 0 right of it, constant 1/2, linear or cubic
inside) and all forces in N per node (the PD equation multiplied by the nodal volume V),

    M a = -K u + f,   u = [u_FE; u_PD],
    M = diag(m_FE^alpha, m_PD^(1-alpha)),
    K = blockdiag(K_FE^alpha, K_PD^(1-alpha)) + kappa_n B^T B,   B = [-N, S],

where N interpolates the FE field linearly at the coupled PD points (every PD point left of or
at x_hi) and S selects those PD points: the constraint is z = u_PD(coupled) - N u_FE = 0.

Weights (all exact integrals of the polynomial pieces of alpha, 4-point Gauss):

* FE element e: alpha_e = mean of alpha over the element (its energy is exact for linear u);
* FE node j:    m_j = rho A * integral of alpha N_j (row-sum lumping of the weighted consistent mass);
* PD bond ij:   w_ij = mean of (1 - alpha) over the bond segment [x_i, x_j];
* PD node i:    m_i = rho V * mean of (1 - alpha) over its cell [x_i - dx/2, x_i + dx/2];
* nodal mass weights below ``alpha_min`` are raised to ``alpha_min`` (they never vanish with
  integrated weights, but can be small at the overlap ends).

kappa_n (N/m) is the penalty stiffness per coupled PD point: ``kappa`` itself with
``kappa_scaling = "nodal"`` (default), ``kappa * V_PD`` with ``"per_volume"`` (kappa in N/m^4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.cases.bar import Case
from pdfe.cases.loader import case_digest
from pdfe.solvers.bar.fe import element_interpolation
from pdfe.solvers.bar.grids import end_drive, fe_lattice, initial_displacement, pd_lattice
from pdfe.solvers.bar.pd import Bonds, bond_stiffness, find_bonds, micromodulus
from pdfe.solvers.couplings.alpha import _INNER, WEIGHTS, _fe_masses, alpha_moments  # noqa: F401 - re-exported
from pdfe.solvers.factory import check_dim, check_role
from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver
from pdfe.solvers.integrators.stability import UnstableTimeStepError, critical_time_step


@dataclass(frozen=True)
class ArlequinModel:
    """The assembled blended model. Global dofs: FE nodes 0..n_fe-1, then PD nodes.

    Units: x (m), masses (kg), stiffnesses (N/m), kappa_node (N/m).
    """

    x_fe: np.ndarray
    x_pd: np.ndarray
    x_lo: float
    x_hi: float
    alpha_elem: np.ndarray  # FE element weights (mean of alpha)
    mass_weight_fe: np.ndarray  # m_j / m_j(unweighted)
    mass_weight_pd: np.ndarray  # m_i / (rho V)
    bonds: Bonds  # PD bonds (indices into x_pd), beta already multiplied by the bond weight
    bond_weight: np.ndarray
    coupled: np.ndarray  # PD indices (into x_pd) carrying a penalty spring
    N: sp.csr_matrix  # (n_coupled x n_fe) FE interpolation at the coupled PD points
    kappa_node: float
    mass: np.ndarray
    k_models: sp.csr_matrix  # weighted FE and PD blocks (no penalty)
    k_penalty_unit: sp.csr_matrix  # B^T B (dimensionless); K = k_models + kappa_node * this
    order: np.ndarray  # global dof k holds concatenated [FE, PD] entry order[k] (dofs sorted by x)

    @property
    def n_fe(self) -> int:
        return self.x_fe.size

    @property
    def x(self) -> np.ndarray:
        """Coordinates (m) of the global dofs (sorted by x; FE first where an FE and a PD node coincide)."""
        return np.concatenate([self.x_fe, self.x_pd])[self.order]

    @property
    def fe_dofs(self) -> np.ndarray:
        """Global indices of the FE nodes, in increasing x."""
        return self._inverse[: self.n_fe]

    @property
    def pd_dofs(self) -> np.ndarray:
        """Global indices of the PD nodes, in increasing x."""
        return self._inverse[self.n_fe :]

    @property
    def _inverse(self) -> np.ndarray:
        inv = np.empty_like(self.order)
        inv[self.order] = np.arange(self.order.size)
        return inv

    @property
    def stiffness(self) -> sp.csr_matrix:
        return (self.k_models + self.kappa_node * self.k_penalty_unit).tocsr()


def overlap_zone(case: Case) -> tuple[int, float, float]:
    """First overlap FE element e0 and the overlap ends x_lo, x_hi (m): ``overlap_elements`` whole
    FE elements centred on ``coupling.x_interface`` to within half an element."""
    xf = fe_lattice(case)
    h = xf[1] - xf[0]
    n_el = case.arlequin.overlap_elements
    e0 = int(round(case.coupling.x_interface / h - 0.5 * n_el))
    if e0 < 1 or e0 + n_el > xf.size - 2:
        raise ValueError(
            f"arlequin.overlap_elements = {n_el} elements of {h:.6g} m around coupling.x_interface = "
            f"{case.coupling.x_interface} m does not fit inside (0, L = {case.geometry.L}) m with room for both models"
        )
    return e0, float(xf[e0]), float(xf[e0 + n_el])


def kappa_per_node(case: Case) -> float:
    """Penalty stiffness (N/m) of one coupled PD point for ``case.arlequin.kappa`` in its scaling."""
    cfg = case.arlequin
    scaling = cfg.kappa_scaling
    if scaling == "nodal":
        return float(cfg.kappa)
    if scaling == "per_volume":
        return float(cfg.kappa) * case.geometry.A * case.pd_dx
    raise ValueError(f"arlequin.kappa_scaling = {scaling!r} is not valid; valid: 'nodal', 'per_volume'")


def _fe_part(
    case: Case, x_fe: np.ndarray, x_lo: float, x_hi: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, sp.csr_matrix]:
    """FE element weights alpha_e, mass weights, unweighted lumped masses (kg) and the weighted stiffness (N/m)."""
    cfg = case.arlequin
    E, A, rho = case.material.E, case.geometry.A, case.material.rho
    a, b = x_fe[:-1], x_fe[1:]
    h = b - a
    alpha_e = alpha_moments(cfg.weight, a, b, x_lo, x_hi)[0] / h
    n_fe = x_fe.size
    m_full = np.zeros(n_fe)
    m_full[:-1] += 0.5 * rho * A * h
    m_full[1:] += 0.5 * rho * A * h
    mass_kind = "constant" if cfg.mass_weight == "constant" else cfg.weight  # constant: masses blended with 1/2
    w_fe = np.maximum(_fe_masses(mass_kind, x_fe, x_lo, x_hi, rho, A) / m_full, cfg.alpha_min)
    ke = alpha_e * E * A / h
    i = np.arange(n_fe - 1)
    k_fe = sp.csr_matrix(
        (
            np.concatenate([ke, ke, -ke, -ke]),
            (np.concatenate([i, i + 1, i, i + 1]), np.concatenate([i, i + 1, i + 1, i])),
        ),
        shape=(n_fe, n_fe),
    )
    return alpha_e, w_fe, m_full, k_fe


def _pd_part(
    case: Case, x_pd: np.ndarray, x_lo: float, x_hi: float
) -> tuple[np.ndarray, Bonds, np.ndarray, np.ndarray, sp.csr_matrix]:
    """PD cell-mean mass weights, bonds with segment-mean weights (and the weights), volumes (m^3), stiffness (N/m)."""
    cfg = case.arlequin
    E, A, dx, delta = case.material.E, case.geometry.A, case.pd_dx, case.delta
    mass_kind = "constant" if cfg.mass_weight == "constant" else cfg.weight
    c0, _ = alpha_moments(mass_kind, x_pd - 0.5 * dx, x_pd + 0.5 * dx, x_lo, x_hi)
    w_pd = np.maximum(1.0 - c0 / dx, cfg.alpha_min)
    raw = find_bonds(x_pd, np.full(x_pd.size, dx), delta, case.pd.partial_volumes)
    s0, _ = alpha_moments(cfg.weight, x_pd[raw.i], x_pd[raw.j], x_lo, x_hi)
    w_b = 1.0 - s0 / raw.length
    bonds = Bonds(raw.i, raw.j, raw.length, raw.beta_ij * w_b, raw.beta_ji * w_b)
    vol = np.full(x_pd.size, A * dx)
    return w_pd, bonds, w_b, vol, bond_stiffness(bonds, vol, micromodulus(E, A, delta), x_pd.size)


def assemble(case: Case, kappa_node: float | None = None) -> ArlequinModel:
    """Assemble the blended mass (kg) and stiffness (N/m) of ``case`` (vectorised, sparse)."""
    cfg = case.arlequin
    if cfg.weight not in WEIGHTS:
        raise ValueError(f"arlequin.weight = {cfg.weight!r} is not valid; valid: {', '.join(WEIGHTS)}")
    e0, x_lo, x_hi = overlap_zone(case)
    tol = 1e-9 * case.geometry.L
    # FE part: nodes 0 .. e0 + n_el on the FE lattice, i.e. [0, x_hi]
    x_fe = fe_lattice(case)[: e0 + cfg.overlap_elements + 1]
    # PD part: every lattice node whose cell reaches into the overlap, up to x = L
    xp_all = pd_lattice(case)
    x_pd = xp_all[xp_all + 0.5 * case.pd_dx > x_lo + tol]
    if x_pd[0] <= tol:
        raise ValueError("the Arlequin PD part reaches x = 0: move coupling.x_interface right or shrink the overlap")
    alpha_e, w_fe, m_fe_full, k_fe = _fe_part(case, x_fe, x_lo, x_hi)
    w_pd, bonds, w_b, vol, k_pd = _pd_part(case, x_pd, x_lo, x_hi)

    # penalty: z = u_PD(coupled) - N u_FE
    coupled = np.flatnonzero(x_pd <= x_hi + tol)
    N = element_interpolation(x_fe, np.minimum(x_pd[coupled], x_fe[-1]))
    nc, n_pd = coupled.size, x_pd.size
    S = sp.csr_matrix((np.ones(nc), (np.arange(nc), coupled)), shape=(nc, n_pd))
    B = sp.hstack([-N, S]).tocsr()
    k_pen = (B.T @ B).tocsr()

    # global dofs sorted by x keep K banded (LAPACK banded eigen-solver for the critical dt)
    order = np.argsort(np.concatenate([x_fe, x_pd]), kind="stable")
    P = sp.csr_matrix((np.ones(order.size), (np.arange(order.size), order)), shape=(order.size, order.size))
    mass = np.concatenate([m_fe_full * w_fe, case.material.rho * vol * w_pd])[order]
    k_models = (P @ sp.block_diag([k_fe, k_pd], format="csr") @ P.T).tocsr()
    k_pen = (P @ k_pen @ P.T).tocsr()
    kn = kappa_per_node(case) if kappa_node is None else float(kappa_node)
    return ArlequinModel(
        x_fe, x_pd, x_lo, x_hi, alpha_e, w_fe, w_pd, bonds, w_b, coupled, N.tocsr(), kn, mass, k_models, k_pen, order
    )


def free_mask(model: ArlequinModel, case: Case) -> np.ndarray:
    """Dofs that move under central differences: all but FE x = 0 and the driven PD end (if driven)."""
    free = np.ones(model.mass.size, dtype=bool)
    free[model.fe_dofs[0]] = False
    if case.loading.drive is not None:
        free[model.pd_dofs[-1]] = False
    return free


def critical_dt(model: ArlequinModel, free: np.ndarray, kappa_node: float | None = None) -> float:
    """Exact critical time step (s) of central differences, 2 / omega_max of M^-1 K (penalty included)."""
    kn = model.kappa_node if kappa_node is None else kappa_node
    return critical_time_step(model.mass, (model.k_models + kn * model.k_penalty_unit).tocsr(), free)


def largest_stable_kappa(model: ArlequinModel, free: np.ndarray, dt: float, rel_tol: float = 1e-3) -> float:
    """Largest penalty stiffness per coupled point (N/m) with critical dt >= ``dt`` (s), by bisection
    in log(kappa); 0 when even the unpenalised blend is unstable at ``dt``."""
    if critical_dt(model, free, 0.0) < dt:
        return 0.0
    hi = max(model.kappa_node, 1e-300)
    lo = hi
    while critical_dt(model, free, lo) < dt:
        hi, lo = lo, lo / 10.0
        if lo < 1e-30 * model.kappa_node:
            return 0.0
    if lo == hi:
        return hi
    while hi / lo > 1 + rel_tol:
        mid = math.sqrt(lo * hi)
        if critical_dt(model, free, mid) >= dt:
            lo = mid
        else:
            hi = mid
    return lo


def build_arlequin(case: Case, role: str = "reference") -> CentralDifferenceSolver:
    """The penalty-Arlequin FE|PD solver of ``case`` (kind ``arlequin``); its coupling zone
    (reported by ``describe()``) is the overlap (x_lo, x_hi) in m. A plate case (dim = 2) gets the
    overlap band of ``solvers.couplings.plate_arlequin``, a breaking one (``material.G0``) that of
    ``solvers.couplings.plate_arlequin_fracture``.

    Refuses (UnstableTimeStepError) a kappa for which dt exceeds the critical time step, naming
    the largest stable kappa and the largest stable dt.
    """
    check_role(role, ("reference",), "arlequin")
    check_dim(case, (1, 2), "arlequin")
    if case.dim == 2 and case.fracture:  # breaking bonds: solvers.couplings.plate_arlequin_fracture
        from pdfe.solvers.couplings.plate_arlequin_fracture import build_arlequin_fracture

        return build_arlequin_fracture(case)
    if case.dim == 2:  # the plate's overlap band (solvers.couplings.plate_arlequin)
        from pdfe.solvers.couplings.plate_arlequin import build_plate_arlequin

        return build_plate_arlequin(case, role)
    model = assemble(case)
    free = free_mask(model, case)
    dt = case.time.dt
    dt_c = critical_dt(model, free)
    if dt > dt_c:
        k_max = largest_stable_kappa(model, free, dt)
        scale = model.kappa_node / case.arlequin.kappa
        scaling = case.arlequin.kappa_scaling
        if k_max > 0:
            hint = (
                f"the largest stable arlequin.kappa for dt = {dt:.6g} s is {k_max / scale:.4g} "
                f"({scaling} scaling; {k_max:.4g} N/m per coupled PD point)"
            )
        else:
            hint = (
                f"no kappa is stable at dt = {dt:.6g} s: the blend without penalty has dt_crit = "
                f"{critical_dt(model, free, 0.0):.6g} s"
            )
        raise UnstableTimeStepError(
            f"arlequin solver: time step dt = {dt:.6g} s exceeds the critical time step dt_crit = {dt_c:.6g} s "
            f"of the blend with arlequin.kappa = {case.arlequin.kappa:.4g} "
            f"({scaling} scaling; {model.kappa_node:.4g} N/m per coupled PD point); "
            f"choose dt <= {dt_c:.6g} s, or lower kappa: {hint}"
        )
    tip = int(model.pd_dofs[-1])
    return CentralDifferenceSolver(
        kind="arlequin",
        name="arlequin",
        x=model.x,
        mass=model.mass,
        stiffness=model.stiffness,
        dt=dt,
        fixed=[int(model.fe_dofs[0])],
        drive=end_drive(case, tip),
        u0=initial_displacement(case, model.x),
        probes=[tip],
        subdomains={"fe": ("fe", model.fe_dofs), "pd": ("pd", model.pd_dofs)},
        dt_critical=dt_c,
        coupling_zone=(model.x_lo, model.x_hi),
        config_digest=case_digest(case),
    )
