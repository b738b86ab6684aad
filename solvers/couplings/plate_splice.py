"""Splice coupling of an FE plate (left) and a PD plate (right) as one monolithic solver.

The bar's splice (``solvers.couplings.splice``, its ``fe_volume = "interpolated"`` form) carried to a plate
whose interface is the line x = x_I; layout as in ``solvers.plate.pd`` (nodes [n, dim] in m, interleaved
dofs, SI units). Derivation and measurements: ``docs/splice.md``, section "Plates".

* FE part: the scikit-fem mesh on [0, x_F], x_F the last FE column left of x_I (``coupling.x_interface``,
  an FE column: x_F = x_I - dx_FE), x = 0 fixed.
* PD part: the PD lattice columns from x_P = x_F + dx_PD to x = Lx (PD owns x_I on matching grids; with FE
  2 dx the PD part starts between two FE columns), the drive on its nodes within delta of Lx.
* PD rows: a PD node's bonds are those of the full PD lattice; a bond whose far end lies left of x_P ends
  at a *virtual* lattice point x_v in the FE part, whose displacement the FE shape functions give,
  u_v = N u_FE (scikit-fem ``probes``; any FE mesh that covers the points: non-matching grids). Each PD
  row is therefore the full-PD row with u_v in place of the missing neighbours.
* FE rows (``splice.variant = "nonsymmetric"``, the paper's form, default): the mesh's rows of its own
  nodes; its last element column [x_F, x_I] (x_F = x_I - dx_FE) is the strip of *coupled elements* whose right
  corners are the PD nodes of column x_I at the FE rows' heights: the FE side is loaded by PD only through
  the strip, as the bar's FE node x_F through its coupled element. A virtual point inside the strip (FE
  2 dx) is interpolated by the strip's shape functions from FE and PD nodes alike. K is non-symmetric.
* ``"symmetric"``: every PD-virtual bond also acts on the FE nodes through N^T (Newton's third law, K
  symmetric, the discrete energy conserved), no strip; bonds between two virtual points are not counted
  (FE carries that region). Ghost forces on the FE nodes within delta of x_P, as on the bar.

Masses: the FE lumped masses, the column x_F's tributary reaching to x_b = x_I - dx_PD/2 (the FE tributaries
and the PD cells then tile the plate, as on the bar); PD nodes rho h dx^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.matching import match_nodes
from pdfe.solvers.plate.fe import FEPlate, build_fe_plate
from pdfe.solvers.plate.pd import (
    calibration_multiplier,
    dofs_of,
    find_bonds,
    micromodulus,
    square_grid,
    stiffness_matrix,
)

VARIANTS = ("nonsymmetric", "symmetric")


@dataclass(frozen=True)
class PlateSpliceModel:
    """The spliced plate. Global nodes: the FE nodes, then the PD nodes; dofs interleaved.

    Units: x (m), mass (kg per dof), stiffness (N/m). ``x_P`` the first PD column, ``x_F`` the last FE one,
    ``x_b = x_P - dx_PD / 2`` the material boundary (m); ``n_virtual`` virtual points in the FE part.
    """

    x: np.ndarray
    n_fe: int
    mass: np.ndarray
    stiffness: sp.csr_matrix
    fixed_dofs: np.ndarray
    fe: FEPlate
    x_F: float
    x_P: float
    x_b: float
    delta: float
    n_virtual: int
    variant: str

    @property
    def fe_nodes(self) -> np.ndarray:
        return np.arange(self.n_fe)

    @property
    def pd_nodes(self) -> np.ndarray:
        return np.arange(self.n_fe, self.x.shape[0])


def assemble(case, variant: str | None = None) -> PlateSpliceModel:
    """The spliced plate's lumped mass (kg) and stiffness (N/m) (see the module docstring)."""
    g, mat, pd = case.geometry, case.material, case.pd
    variant = variant or case.splice_cfg.variant
    if variant not in VARIANTS:
        raise ValueError(f"splice.variant = {variant!r} is not valid; valid: {', '.join(VARIANTS)}")
    if pd.surface_correction:
        raise ValueError("pd.surface_correction is not offered with method splice")
    dx, h_fe, h = pd.dx, case.fe.dx, g.h
    tol = 1e-9 * dx
    x_P = round(case.coupling.x_interface / h_fe) * h_fe  # x_I on an FE column; PD owns it (SPEC "2D")
    x_F = x_P - h_fe
    delta = case.delta
    m_cols = int(math.floor(pd.horizon_factor + 0.5 + 1e-9))  # columns a horizon reaches (delta + dx/2)
    if x_P - m_cols * dx < h_fe - tol or x_F < 2 * h_fe - tol:
        raise ValueError(
            f"splice: coupling.x_interface = {case.coupling.x_interface} m leaves no room for the FE part "
            f"(fe.dx = {h_fe} m) left of the PD horizon (delta = {delta:.4g} m); move it right"
        )
    if x_P > g.Lx - 2 * delta:
        raise ValueError(
            f"splice: coupling.x_interface = {case.coupling.x_interface} m leaves no room for the PD part "
            f"inside Lx = {g.Lx} m"
        )
    # the FE mesh up to x_I; its last column's nodes are PD nodes (the coupled strip is its last element column)
    ext = build_fe_plate(
        x_P, g.Ly, h_fe, mat.E, mat.rho, h, mat.nu, case.fe.element, periodic_y=g.periodic_y, fix_x0=True
    )
    ny = int(round(g.Ly / dx)) + (0 if g.periodic_y else 1)
    nx = int(round(g.Lx / dx)) - int(round(x_P / dx)) + 1
    xp = square_grid(nx, ny, dx, x_P, 0.0)
    own = np.flatnonzero(ext.x[:, 0] < x_P - tol)  # the FE nodes
    col = np.flatnonzero(ext.x[:, 0] >= x_P - tol)  # the column x_I: PD nodes
    n_fe, n_pd = own.size, xp.shape[0]
    dim = xp.shape[1]
    node = np.empty(ext.x.shape[0], dtype=np.int64)  # mesh node -> global node
    node[own] = np.arange(n_fe)
    ia, ib = match_nodes(ext.x[col], xp, 1e-6 * dx)
    if ia.size != col.size:
        raise RuntimeError("splice plate: an FE node of the column x_I has no PD node")
    node[col] = n_fe + ib
    n_glob = dim * (n_fe + n_pd)
    G = sp.csr_matrix(  # mesh dofs -> global dofs
        (np.ones(dim * node.size), (np.arange(dim * node.size), dofs_of(node, dim))), shape=(dim * node.size, n_glob)
    )
    xv = square_grid(m_cols, ny, dx, x_P - m_cols * dx, 0.0)  # virtual lattice points in the FE part
    n_v = xv.shape[0]
    probe = xv.copy()
    probe[:, 0] = np.minimum(probe[:, 0], x_P)
    Nv = sp.csr_matrix(ext.interpolation(probe) @ G)  # u_v = Nv u (global dofs)
    lattice = np.vstack([xv, xp])  # local: virtual first, then real PD
    bonds = find_bonds(lattice, dx, delta, (None, g.Ly if g.periodic_y else None), pd.partial_areas)
    bonds = bonds.subset((bonds.i >= n_v) | (bonds.j >= n_v))  # at least one real PD end
    if pd.calibration != "none":
        bonds = bonds.with_g(
            calibration_multiplier(mat.E, h, dx, pd.horizon_factor, pd.calibration, pd.partial_areas)(bonds.e)
        )
    V = h * dx * dx
    K_lat = stiffness_matrix(bonds, micromodulus(mat.E, h, delta, pd.micromodulus), V, n_v + n_pd)
    pd_dofs = np.arange(dim * n_fe, n_glob)
    S = sp.csr_matrix((np.ones(pd_dofs.size), (np.arange(pd_dofs.size), pd_dofs)), shape=(pd_dofs.size, n_glob))
    T = sp.vstack([Nv, S], format="csr")  # [u_v; u_PD] = T u
    fe_rows = dofs_of(own, dim)
    if variant == "nonsymmetric":  # FE rows: the mesh's rows of its own nodes (the strip included); PD rows: bonds
        k_fe = sp.csr_matrix(ext.stiffness[fe_rows] @ G)
        k_pd = sp.csr_matrix(K_lat[dim * n_v :] @ T)
        K = sp.vstack([k_fe, k_pd], format="csr")
        fe_part = ext
    else:  # bonds' reactions on the FE nodes through N^T, the FE mesh without the strip
        fe_part = build_fe_plate(
            x_F, g.Ly, h_fe, mat.E, mat.rho, h, mat.nu, case.fe.element, periodic_y=g.periodic_y, fix_x0=True
        )
        if not np.allclose(fe_part.x, ext.x[own], atol=tol):
            raise RuntimeError("splice plate: the FE meshes number their nodes differently")
        K = sp.csr_matrix(T.T @ K_lat @ T) + sp.block_diag(
            [fe_part.stiffness, sp.csr_matrix((dim * n_pd, dim * n_pd))], format="csr"
        )
    K = sp.csr_matrix(K)
    K.eliminate_zeros()
    # masses: the FE tributaries tile [0, x_b], x_b = x_I - dx_PD / 2; the PD cells the rest
    m_fe = ext.mass[fe_rows].copy()
    last = np.flatnonzero(np.abs(ext.x[own, 0] - x_F) < tol)
    m_fe[dofs_of(last, dim)] *= (x_P - 0.5 * dx - (x_F - 0.5 * h_fe)) / h_fe
    m_pd = np.full(dim * n_pd, mat.rho * V)  # full cells on free edges too, as the PD reference's
    x = np.vstack([ext.x[own], xp])
    fixed = np.flatnonzero(np.isin(np.arange(n_fe), np.flatnonzero(np.isclose(x[:n_fe, 0], 0.0))))
    return PlateSpliceModel(
        x,
        n_fe,
        np.concatenate([m_fe, m_pd]),
        K,
        dofs_of(fixed, dim),
        fe_part,
        float(x_F),
        float(x_P),
        float(x_P - 0.5 * dx),
        float(delta),
        int(n_v),
        variant,
    )


def nonsymmetric_critical_step(mass: np.ndarray, stiffness: sp.spmatrix, free: np.ndarray) -> float:
    """Critical step (s) 2 / sqrt(lambda_max) of central differences on the non-symmetric operator (the bar
    splice's rule: one shift-invert eigenvalue about the Gershgorin bound); ValueError when the top
    eigenvalue is not real and positive (central differences would grow for every dt)."""
    from pdfe.solvers.integrators.stability import top_eigenvalues

    lam = top_eigenvalues(mass, stiffness, free)[0]
    if abs(lam.imag) > 1e-8 * abs(lam) or lam.real <= 0:
        raise ValueError(
            f"splice plate: M^-1 K has a non-real or non-positive top eigenvalue {lam}; central differences are "
            "unstable for every time step"
        )
    return 2.0 / math.sqrt(lam.real)


def build_plate_splice(case, role: str = "reference"):
    """The spliced FE|PD plate solver of ``case`` (kind ``splice``, dim = 2): x = 0 fixed, the drive on the PD
    nodes within delta of Lx, the source on the nodal volumes; coupling zone (x_b - delta, x_b + delta) (m).
    The critical step is the non-symmetric operator's (``splice_critical_time_step``: refused when its top
    eigenvalues are not real)."""
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver
    from pdfe.solvers.plate.factory import _probes, edge_drive, point_source

    if case.fracture:
        raise ValueError(
            f"case {case.name!r} breaks bonds (material.G0): its splice plate is "
            "solvers.couplings.plate_splice_fracture "
            "(build it with build_solver('splice', case))"
        )
    m = assemble(case)
    x = m.x
    drive = edge_drive(case, x, case.delta)
    free = np.ones(m.mass.size, dtype=bool)
    free[m.fixed_dofs] = False
    if drive is not None:
        free[np.asarray(drive.dofs, dtype=np.int64)] = False
    if m.variant == "symmetric":
        dt_c = None  # symmetric: the integrator's own (cached) eigen-solve
    else:
        dt_c = nonsymmetric_critical_step(m.mass, m.stiffness, free)
    return CentralDifferenceSolver(
        kind="splice",
        name=f"splice-{m.variant}",
        x=x,
        mass=m.mass,
        stiffness=m.stiffness,
        dt=case.time.dt,
        fixed=m.fixed_dofs,
        drive=drive,
        load=point_source(case, x, m.mass[0::2] / case.material.rho),
        probes=_probes(x, case),
        subdomains={"fe": ("fe", m.fe_nodes), "pd": ("pd", m.pd_nodes)},
        dt_critical=dt_c,
        coupling_zone=(m.x_b - m.delta, m.x_b + m.delta),
        config_digest=case_digest(case),
    )
