"""Splice coupling of an FE bar (left) and a PD bar (right), one monolithic solver (paper Sect. 3.3).

After Galvanetto et al. (2016) and Zaccariotto et al. (2017): the FE and PD parts do not overlap.
PD points near the interface "see" FE nodes inside their horizon and bond to them; FE nodes only
see their elements, the last of which (the *coupled element*) joins the last FE node to the first
PD node. Each row of the global stiffness is therefore the row of the model that owns the node,
and K is non-symmetric (a PD row has terms in FE columns that the FE rows do not return).

Geometry (SI units, see ``docs/splice.md``):

* FE nodes: the FE lattice x_j = j dx_FE, j = 0..F, with x_F the last FE node <= x_I.
* PD nodes: the PD lattice x_i = i dx_PD from the first node x_P with x_P - x_F >= dx_PD / 2 up
  to x = L, so the coupled element has length h_c = x_P - x_F in [dx_PD / 2, 3 dx_PD / 2) (h_c =
  dx_PD whenever x_F lies on the PD lattice).
* Material boundary x_b = x_P - dx_PD / 2: the PD cells [x_i - dx/2, x_i + dx/2] tile [x_b, L + dx/2]
  and the FE tributary lengths T_j (half of each adjacent element; T_F = [x_F - h/2, x_b]) tile
  [0, x_b]. The lumped masses are rho A |cell| and rho A |T_j|, so the total mass equals that of
  the PD reference.

Volume an FE node carries in a PD bond (``fe_volume``):

* ``"tributary"`` (default): V_ij = A |T_j ∩ [x_i - delta, x_b]|, the part of the FE node's
  tributary length inside PD node i's horizon. This is SPEC's partial-volume rule with the FE
  tributary in place of the PD cell; for equal spacing with x_I on the PD lattice it *is* the PD
  reference's beta_j A dx. For any spacing the volume seen on the left of a PD node equals the
  volume on its right (delta - dx/2 in A units), which is exactly what the patch test needs.
* ``"interpolated"``: PD node i bonds to the virtual PD lattice points x_P - m dx_PD in the FE part,
  with the PD reference's beta and volume A dx_PD, their displacements interpolated linearly from
  the FE nodes (u_v = N u_FE); FE node j then carries sum_v N_vj beta_iv A dx_PD.

Variants (``case.splice.variant``):

* ``"nonsymmetric"`` (the paper's): the PD-FE bond force acts on the PD node only; the FE nodes
  receive no reaction from PD bonds, only the coupled-element force EA/h_c (u_P - u_F) at x_F.
  The coupled element contributes to the FE row only. Exact under uniform strain (patch test).
* ``"symmetric"``: every PD-FE bond also acts on its FE node (Newton's third law, K symmetric,
  the discrete energy is conserved) and the coupled element is dropped (it would carry the load a
  second time). This leaves ghost forces on the FE nodes within delta of x_b (measured in the
  tests and ``docs/splice.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.cases.bar import Case
from pdfe.cases.loader import case_digest
from pdfe.solvers.bar.fe import element_interpolation, fe_bar_matrices
from pdfe.solvers.bar.grids import end_drive, fe_lattice, initial_displacement, pd_lattice
from pdfe.solvers.bar.pd import bond_stiffness, find_bonds, max_neighbour_offset, micromodulus, partial_volume
from pdfe.solvers.factory import check_dim, check_role
from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver
from pdfe.solvers.integrators.stability import top_eigenvalues

VARIANTS = ("nonsymmetric", "symmetric")
FE_VOLUMES = ("tributary", "interpolated")


@dataclass(frozen=True)
class SpliceLayout:
    """Node sets of the splice model; the global node order is [FE nodes 0..F, PD nodes P..N]."""

    x_fe: np.ndarray  # FE node coordinates (m), x_fe[0] = 0, x_fe[-1] = x_F
    x_pd: np.ndarray  # PD node coordinates (m), x_pd[0] = x_P, x_pd[-1] = L
    dx_pd: float  # PD spacing (m)
    delta: float  # horizon (m)
    h_c: float  # coupled-element length x_P - x_F (m)
    x_b: float  # material boundary x_P - dx_PD / 2 (m)
    trib_lo: np.ndarray  # FE tributary intervals [lo, hi] (m); they tile [0, x_b]
    trib_hi: np.ndarray

    @property
    def n_fe(self) -> int:
        """Number of FE nodes (global indices 0..n_fe-1)."""
        return self.x_fe.size

    @property
    def x(self) -> np.ndarray:
        """All node coordinates (m) in global order."""
        return np.concatenate([self.x_fe, self.x_pd])


def splice_layout(case: Case) -> SpliceLayout:
    """FE and PD node sets, coupled-element length and tributary intervals for ``case`` (m)."""
    xf, xp = fe_lattice(case), pd_lattice(case)
    dx, delta, L = case.pd_dx, case.delta, case.geometry.L
    tol = 1e-9 * L
    f = int(np.searchsorted(xf, case.coupling.x_interface + tol, side="right")) - 1
    x_fe = xf[: f + 1]
    p = int(np.searchsorted(xp, x_fe[-1] + 0.5 * dx - tol, side="left"))
    if f < 1 or p > xp.size - 2:
        raise ValueError(
            f"splice: coupling.x_interface = {case.coupling.x_interface} m leaves no FE element or fewer than "
            f"2 PD nodes (fe.dx = {case.fe_dx:.6g} m, pd.dx = {dx:.6g} m, L = {L} m)"
        )
    x_pd = xp[p:]
    h_c = float(x_pd[0] - x_fe[-1])
    x_b = float(x_pd[0] - 0.5 * dx)
    h = np.diff(x_fe)
    trib_lo = x_fe - 0.5 * np.concatenate([[0.0], h])
    trib_hi = np.concatenate([x_fe[:-1] + 0.5 * h, [x_b]])
    if x_b - delta - dx < 0.0:
        raise ValueError(
            f"splice: the horizon of the first PD node (delta = {delta:.6g} m) reaches x = 0; "
            f"move coupling.x_interface = {case.coupling.x_interface} m to the right"
        )
    return SpliceLayout(x_fe, x_pd, dx, delta, h_c, x_b, trib_lo, trib_hi)


def fe_bond_volumes(lay: SpliceLayout, A: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PD-FE bonds with tributary volumes: (PD local index i, FE index j, |x_j - x_i| (m), V_ij (m^3)).

    V_ij = A |T_j ∩ [x_i - delta, x_b]|, the part of FE node j's tributary length inside PD node
    i's horizon; the bond force on PD node i is c V_i V_ij (u_j - u_i) / |x_j - x_i| (N).
    Vectorised over the few PD nodes within delta of x_b and the FE nodes they reach.
    """
    delta = lay.delta
    near_pd = np.flatnonzero(lay.x_pd - delta < lay.x_b)
    near_fe = np.flatnonzero(lay.trib_hi > lay.x_b - delta)
    xi = lay.x_pd[near_pd][:, None]
    lo = np.maximum(lay.trib_lo[near_fe][None, :], xi - delta)
    hi = np.minimum(lay.trib_hi[near_fe][None, :], lay.x_b)
    w = A * np.clip(hi - lo, 0.0, None)
    ii, jj = np.nonzero(w > 1e-14 * A * lay.dx_pd)
    i, j = near_pd[ii], near_fe[jj]
    return i, j, np.abs(lay.x_fe[j] - lay.x_pd[i]), w[ii, jj]


def pd_fe_block(
    lay: SpliceLayout, E: float, A: float, fe_volume: str = "tributary"
) -> tuple[sp.csr_matrix, sp.csr_matrix, np.ndarray]:
    """Bonds of the PD rows into the FE part: C_f (n_pd x n_fe), C_p (n_pd x n_pd) and diagonal d (n_pd), all N/m.

    Force on PD node i from its bonds into the FE part: f_i = sum_j C_f[i, j] u_j + sum_k
    C_p[i, k] u_k - d_i u_i, so K_pf = -C_f and K_pp gets C_p and d added. C_p is zero except for
    ``interpolated`` when a virtual point falls inside the coupled element (h_c > dx_PD), whose
    displacement then interpolates between x_F and the first PD node.
    """
    c = micromodulus(E, A, lay.delta)
    V = A * lay.dx_pd
    n_pd, n_fe = lay.x_pd.size, lay.n_fe
    if fe_volume == "tributary":
        i, j, d, w = fe_bond_volumes(lay, A)
        k = c * V * w / d
        C = sp.csr_matrix((k, (i, j)), shape=(n_pd, n_fe))
        diag = np.bincount(i, weights=k, minlength=n_pd)
        return C, sp.csr_matrix((n_pd, n_pd)), diag
    if fe_volume == "interpolated":
        dx, delta = lay.dx_pd, lay.delta
        m = np.arange(1, max_neighbour_offset(dx, delta) + 1)
        xv = lay.x_pd[0] - m * dx  # virtual PD lattice points in the FE part
        near_pd = np.flatnonzero(lay.x_pd - delta < lay.x_b)
        dist = lay.x_pd[near_pd][:, None] - xv[None, :]
        beta = partial_volume(dist, delta, dx)
        kv = c * V * V * beta / dist  # (near_pd x virtual), N/m: bond to virtual point v
        rows = np.repeat(near_pd, xv.size)
        cols = np.tile(np.arange(xv.size), near_pd.size)
        Kv = sp.csr_matrix((kv.ravel(), (rows, cols)), shape=(n_pd, xv.size))
        # u_v = N [u_FE, u_P]: FE elements plus the coupled element x_F -> x_P
        N = element_interpolation(np.append(lay.x_fe, lay.x_pd[0]), xv)
        CN = sp.csr_matrix(Kv @ N)
        C_p = sp.csr_matrix(
            (np.asarray(CN[:, n_fe].todense()).ravel(), (np.arange(n_pd), np.zeros(n_pd, dtype=int))),
            shape=(n_pd, n_pd),
        )
        diag = np.zeros(n_pd)
        diag[near_pd] = kv.sum(axis=1)
        return sp.csr_matrix(CN[:, :n_fe]), C_p, diag
    raise ValueError(f"splice.fe_volume = {fe_volume!r} is not valid; valid: {', '.join(FE_VOLUMES)}")


def splice_matrices(
    case: Case, variant: str | None = None, fe_volume: str | None = None
) -> tuple[np.ndarray, sp.csr_matrix, SpliceLayout]:
    """Lumped mass (kg), global stiffness (N/m) and layout of the splice model of ``case``.

    Rows 0..F are FE rows (elements, incl. the coupled element in the non-symmetric variant),
    rows F+1.. are PD rows (bonds to PD nodes and to FE nodes inside the horizon).
    """
    variant = variant or case.splice.variant
    fe_volume = fe_volume or case.splice.fe_volume
    if variant not in VARIANTS:
        raise ValueError(f"splice.variant = {variant!r} is not valid; valid: {', '.join(VARIANTS)}")
    E, A, rho = case.material.E, case.geometry.A, case.material.rho
    lay = splice_layout(case)
    if case.pd.transition_length > 0:  # graded transition zone on the PD part (solvers/couplings/transition.py)
        from pdfe.solvers.couplings.transition import splice_matrices_with_zone

        return (*splice_matrices_with_zone(case, lay), lay)
    n_fe, n_pd = lay.n_fe, lay.x_pd.size
    F = n_fe - 1
    m_fe, k_fe = fe_bar_matrices(lay.x_fe, E, A, rho)
    m_fe[F] = rho * A * (lay.trib_hi[F] - lay.trib_lo[F])  # half the last element + (h_c - dx/2)
    m_pd = np.full(n_pd, rho * A * lay.dx_pd)
    bonds = find_bonds(lay.x_pd, np.full(n_pd, lay.dx_pd), lay.delta, case.pd.partial_volumes)
    k_pp = bond_stiffness(bonds, np.full(n_pd, A * lay.dx_pd), micromodulus(E, A, lay.delta), n_pd)
    C, C_p, diag = pd_fe_block(lay, E, A, fe_volume)
    k_pp = k_pp + sp.diags(diag) - C_p
    k_pf = -C
    if variant == "nonsymmetric":
        kc = E * A / lay.h_c  # coupled element, FE row F only
        k_fe = k_fe + sp.csr_matrix(([kc], ([F], [F])), shape=(n_fe, n_fe))
        k_fp = sp.csr_matrix(([-kc], ([F], [0])), shape=(n_fe, n_pd))
    else:  # bond reactions on the FE nodes, no coupled element
        k_fe = k_fe + sp.diags(np.asarray(C.sum(axis=0)).ravel())
        k_fp = -C.T
    K = sp.bmat([[k_fe, k_fp], [k_pf, k_pp]], format="csr")
    K.eliminate_zeros()
    return np.concatenate([m_fe, m_pd]), K, lay


def splice_critical_time_step(mass: np.ndarray, stiffness: sp.spmatrix, free: np.ndarray) -> float:
    """Critical time step (s) 2 / sqrt(lambda_max) of central differences on the non-symmetric splice operator.

    Raises ValueError when the top eigenvalues of M^-1 K are not real: a complex pair makes
    central differences grow for every dt.
    """
    vals = top_eigenvalues(mass, stiffness, free)
    lam = vals[0]
    if np.any(np.abs(vals.imag) > 1e-8 * abs(lam)) or lam.real <= 0:
        raise ValueError(
            f"splice: M^-1 K has non-real or non-positive top eigenvalues {vals}; central differences are "
            "unstable for every time step"
        )
    return 2.0 / math.sqrt(lam.real)


def _zone_end(case: Case, lay: SpliceLayout) -> float:
    """Right end (m) of the coupling zone: the PD nodes bonded to FE nodes, and the transition zone if any."""
    if case.pd.transition_length > 0:
        from pdfe.solvers.couplings.transition import coupling_zone_end

        return coupling_zone_end(case, lay.x_b)
    return lay.x_b + lay.delta


def build_splice(case: Case, role: str = "reference") -> CentralDifferenceSolver:
    """Monolithic splice solver for ``case``: FE node x = 0 fixed, drive and probe on the PD node x = L.

    Its coupling zone (reported by ``describe()``) is (x_b - delta, x_b + delta) (m): the FE
    nodes whose tributary a PD horizon reaches and the PD nodes that bond to FE nodes. A plate case
    (dim = 2) gets ``solvers.couplings.plate_splice``.
    """
    check_role(role, ("reference",), "splice")
    check_dim(case, (1, 2), "splice")
    if case.dim == 2 and case.fracture:  # breaking bonds: solvers.couplings.plate_splice_fracture
        from pdfe.solvers.couplings.plate_splice_fracture import build_splice_fracture

        return build_splice_fracture(case)
    if case.dim == 2:  # PD bonds into the FE plate's shape functions (solvers.couplings.plate_splice)
        from pdfe.solvers.couplings.plate_splice import build_plate_splice

        return build_plate_splice(case, role)
    mass, K, lay = splice_matrices(case)
    return splice_solver(case, mass, K, lay, f"splice-{case.splice.variant}", case_digest(case))


def splice_solver(
    case: Case, mass: np.ndarray, K: sp.csr_matrix, lay: SpliceLayout, name: str, config_digest: str = ""
) -> CentralDifferenceSolver:
    """The splice solver of ``case`` over its matrices (``mass`` kg, ``K`` N/m, node order of ``lay``): FE node
    x = 0 fixed, the drive (if any) and the probe on the PD node x = L, central differences at ``case.time.dt``
    below the operator's critical step. ``config_digest``: the case's digest when the matrices are its own."""
    x = lay.x
    n_fe = lay.n_fe
    tip = x.size - 1
    free = np.ones(x.size, dtype=bool)
    free[0] = False
    if case.loading.drive is not None:
        free[tip] = False
    return CentralDifferenceSolver(
        kind="splice",
        name=name,
        x=x,
        mass=mass,
        stiffness=K,
        dt=case.time.dt,
        fixed=[0],
        drive=end_drive(case, tip),
        u0=initial_displacement(case, x),
        probes=[tip],
        subdomains={"fe": ("fe", np.arange(n_fe)), "pd": ("pd", np.arange(n_fe, x.size))},
        dt_critical=splice_critical_time_step(mass, K, free),
        coupling_zone=(lay.x_b - lay.delta, _zone_end(case, lay)),
        config_digest=config_digest,
    )
