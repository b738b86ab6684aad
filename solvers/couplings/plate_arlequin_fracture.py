"""Penalty Arlequin of a breaking plate (``material.G0``): FE left, PD with PMB bonds right, blended in a band.

The elastic plate Arlequin (``solvers.couplings.plate_arlequin``, derivation in docs/arlequin.md) on a fracture
case's geometry (origin, free edges, edge tractions, the notch; docs/fracture.md, "Arlequin and Splice with
breaking bonds"):

* overlap band [x_lo, x_hi]: ``arlequin.overlap_elements`` FE columns (x0 + k fe.dx) centred on
  ``coupling.x_interface`` to within half an element;
* FE part (``solvers.couplings.notched_fe``): quads on [x0, x_hi], the notch's nodes split, element stiffness
  weighted by the mean of alpha over the element, nodal masses and traction loads by int alpha N_j;
* PD part: the case's PD lattice (``pd.grid``) from the first column whose cell reaches past x_lo; its bonds follow
  the PMB law with the weight g = 1 - mean alpha over the bond's x-extent (force and energy scaled, s0 not);
  masses and traction loads weighted by 1 - alpha over the cell; bonds crossing a crack broken at t = 0;
* **the band's bonds never break** (every bond of weight g < 1, i.e. every bond with an end in the band or
  crossing it, is no-fail): the blended energy there is not a material's, a broken bond of weight g would
  dissipate g w(s0) and leave an FE field the crack cannot open; the handshake region stays undamaged (as
  PeriLab's and the literature's). Damage the load makes within ``schwarz.damage_margin`` of the band stops the
  run (``damage_at_interface``, ``coupling_manager.crack_metrics``);
* penalty: every PD node with x <= x_hi tied to the FE field at its position (kappa_n per component).

Monolithic: M a = f_ext - (K_FE^alpha + kappa_n B^T B) u + f_PMB^(1-alpha)(u_PD), symmetric, stepped by
:class:`~pdfe.solvers.plate.coupled_fracture.CoupledFractureSolver`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.couplings.alpha import WEIGHTS
from pdfe.solvers.couplings.plate_arlequin import alpha_at, column_weights, kappa_per_node, mean_alpha
from pdfe.solvers.plate.pd import PlateBonds, dofs_of, find_bonds, micromodulus, stiffness_matrix
from pdfe.solvers.plate.pmb import BROKEN, NO_FAIL


@dataclass
class ArlequinFractureModel:
    """Global nodes: the FE nodes (split copies included), then the PD nodes; dofs interleaved. ``mass`` (kg per
    dof), ``k_fe`` (alpha-weighted FE, N/m), ``k_pen_unit`` (B^T B, -), ``kappa_node`` (N/m), ``bonds`` among the PD
    nodes (g the weight), ``states`` (uint8 per bond), ``f`` (N per dof, times the ramp profile)."""

    x: np.ndarray
    n_fe: int
    x_lo: float
    x_hi: float
    mass: np.ndarray
    k_fe: sp.csr_matrix
    k_pen_unit: sp.csr_matrix
    kappa_node: float
    bonds: PlateBonds
    states: np.ndarray
    c: float
    volume: float
    f: np.ndarray
    ramp: float

    @property
    def n_pd(self) -> int:
        return int(self.x.shape[0] - self.n_fe)

    @property
    def select(self) -> sp.csr_matrix:
        """S ([2 n_pd, dofs]): the PD nodes' dofs."""
        d = dofs_of(self.n_fe + np.arange(self.n_pd))
        return sp.csr_matrix((np.ones(d.size), (np.arange(d.size), d)), shape=(d.size, self.mass.size))

    def tangent(self, kappa_node: float | None = None) -> sp.csr_matrix:
        """The linearised operator at rest (N/m): K_FE^alpha + the intact bonds' tangent + kappa_n B^T B."""
        kn = self.kappa_node if kappa_node is None else kappa_node
        intact = self.bonds.subset((self.states & BROKEN) == 0)
        S = self.select
        k_pd = stiffness_matrix(intact, self.c, self.volume, self.n_pd)
        return sp.csr_matrix(self.k_fe + S.T @ k_pd @ S + kn * self.k_pen_unit)


def overlap_band(case) -> tuple[float, float]:
    """x_lo, x_hi (m): ``arlequin.overlap_elements`` FE columns x0 + k fe.dx centred on coupling.x_interface to within
    half an element, with at least two FE columns left of it and two horizons of PD right of it."""
    cfg, g = case.arlequin_cfg, case.geometry
    h, n_el = case.fe.dx, cfg.overlap_elements
    e0 = int(round((case.coupling.x_interface - g.x0) / h - 0.5 * n_el))
    x_lo, x_hi = g.x0 + e0 * h, g.x0 + (e0 + n_el) * h
    if e0 < 2 or x_hi > g.x0 + g.Lx - 2 * case.delta - case.pd.dx:
        lo_ok = g.x0 + (2 + 0.5 * n_el) * h
        hi_ok = g.x0 + g.Lx - 2 * case.delta - case.pd.dx - 0.5 * n_el * h
        raise ValueError(
            f"arlequin.overlap_elements = {n_el} elements of fe.dx = {h:.6g} m around coupling.x_interface = "
            f"{case.coupling.x_interface} m gives the overlap [{x_lo:.6g}, {x_hi:.6g}] m, which leaves no room for two "
            f"FE columns left of it or two horizons of PD right of it; valid: x_interface in about "
            f"[{lo_ok:.6g}, {hi_ok:.6g}] m"
        )
    return x_lo, x_hi


def assemble_fracture(case) -> ArlequinFractureModel:
    """The blended breaking plate of a fracture case (module docstring)."""
    from pdfe.solvers.couplings.notched_fe import notched_fe
    from pdfe.solvers.plate.cracks import crossing_bonds
    from pdfe.solvers.plate.fracture_case import crack_segments, no_fail_nodes, plate_grid

    cfg, g, mat, pd = case.arlequin_cfg, case.geometry, case.material, case.pd
    if cfg.weight not in WEIGHTS:
        raise ValueError(f"arlequin.weight = {cfg.weight!r} is not valid; valid: {', '.join(WEIGHTS)}")
    x_lo, x_hi = overlap_band(case)
    kind, mkind = cfg.weight, ("constant" if cfg.mass_weight == "constant" else cfg.weight)
    dx, h, delta = pd.dx, g.h, case.delta
    tol = 1e-9 * dx

    # FE part on [x0, x_hi]: element weights and mass weights by column, the tractions weighted by alpha
    fe = notched_fe(case, x_hi, column_weight=lambda xc: mean_alpha(kind, *_element_span(xc, case), x_lo, x_hi))
    xs = fe.xs
    col = np.clip(np.searchsorted(xs, fe.x[:, 0] - 1e-9 * case.fe.dx), 0, xs.size - 1)
    w_mass_fe = np.maximum(column_weights(mkind, xs, x_lo, x_hi), cfg.alpha_min)[col]
    f_fe, ramp = fe.traction_force(case, weight=lambda x: alpha_at(kind, x, x_lo, x_hi))
    n_fe = fe.n

    # PD part: the lattice nodes whose cell reaches past x_lo
    xall = plate_grid(case)
    xp = xall[xall[:, 0] + 0.5 * dx > x_lo + tol]
    if xp[:, 0].min() - delta <= g.x0 + tol:
        raise ValueError("the Arlequin PD part reaches the left edge: move coupling.x_interface right")
    bonds = find_bonds(xp, dx, delta, None, pd.partial_areas)
    w_b = 1.0 - mean_alpha(kind, xp[bonds.i, 0], xp[bonds.i, 0] + bonds.xi[:, 0], x_lo, x_hi)
    keep = w_b > 0
    bonds = bonds.subset(keep).with_g(w_b[keep])
    V = h * dx * dx
    n_pd = xp.shape[0]
    states = np.zeros(bonds.n, dtype=np.uint8)
    segments = crack_segments(case)
    if segments:
        states[crossing_bonds(xp, bonds.i, bonds.j, segments)] |= BROKEN
    nofail = np.zeros(n_pd, dtype=bool)
    nofail[no_fail_nodes(case, xp)] = True
    states[nofail[bonds.i] | nofail[bonds.j] | (bonds.g < 1.0)] |= NO_FAIL
    xa = xp[:, 0]
    w_mass_pd = np.maximum(1.0 - mean_alpha(mkind, xa - 0.5 * dx, xa + 0.5 * dx, x_lo, x_hi), cfg.alpha_min)
    w_load_pd = 1.0 - mean_alpha(kind, xa - 0.5 * dx, xa + 0.5 * dx, x_lo, x_hi)
    f_pd = _pd_tractions(case, xp, w_load_pd)

    # penalty: z = u_PD(coupled) - N u_FE
    coupled = np.flatnonzero(xa <= x_hi + tol)
    N = fe.interpolation(xp[coupled])
    cd = dofs_of(coupled)
    Sc = sp.csr_matrix((np.ones(cd.size), (np.arange(cd.size), cd)), shape=(cd.size, 2 * n_pd))
    B = sp.csr_matrix(sp.hstack([-N, Sc]))
    x = np.vstack([fe.x, xp])
    mass = np.concatenate([fe.mass * np.repeat(w_mass_fe, 2), np.full(2 * n_pd, mat.rho * V) * np.repeat(w_mass_pd, 2)])
    k_fe = sp.csr_matrix(sp.block_diag([fe.stiffness, sp.csr_matrix((2 * n_pd, 2 * n_pd))], format="csr"))
    return ArlequinFractureModel(
        x=x,
        n_fe=n_fe,
        x_lo=float(x_lo),
        x_hi=float(x_hi),
        mass=mass,
        k_fe=k_fe,
        k_pen_unit=sp.csr_matrix(B.T @ B),
        kappa_node=kappa_per_node(case),
        bonds=bonds,
        states=states,
        c=micromodulus(mat.E, h, delta),
        volume=V,
        f=np.concatenate([f_fe, f_pd]),
        ramp=ramp,
    )


def _element_span(xc: np.ndarray, case) -> tuple[np.ndarray, np.ndarray]:
    """The x-extent (m) of the FE elements of centroid x ``xc`` on the columns x0 + k fe.dx (the band's end x_hi is
    one of them, so every element is a whole column)."""
    g, h = case.geometry, case.fe.dx
    k = np.floor((xc - g.x0) / h).astype(np.int64)
    return g.x0 + k * h, g.x0 + (k + 1) * h


def _pd_tractions(case, xp: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """sigma dx h times ``weight`` per node of the outermost PD row along each loaded edge the PD part reaches (N)."""
    from pdfe.cases.plate import EDGES

    g, dx, h = case.geometry, case.pd.dx, case.geometry.h
    bounds = {"left": g.x0, "right": g.x0 + g.Lx, "bottom": g.y0, "top": g.y0 + g.Ly}
    f = np.zeros(2 * xp.shape[0])
    for tr in case.loading.tractions or []:
        axis, side = EDGES[tr.edge]
        row = np.flatnonzero(np.abs(xp[:, axis] - (bounds[tr.edge] - side * 0.5 * dx)) < 0.25 * dx)
        f[2 * row + axis] += side * tr.sigma * dx * h * weight[row]
    return f


def build_arlequin_fracture(case, name: str = "arlequin"):
    """The breaking Arlequin plate solver of a fracture case (kind ``arlequin``): free edges, the tractions, the
    damage and fracture fields of a breaking solver, coupling zone (x_lo, x_hi) (m). Refuses (UnstableTimeStepError)
    a kappa for which time.dt exceeds the critical step of the operator at rest, naming the largest stable kappa."""
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.integrators.dt_cache import critical_time_step_cached
    from pdfe.solvers.integrators.lumped import Load
    from pdfe.solvers.integrators.stability import UnstableTimeStepError
    from pdfe.solvers.plate.bond_rows import bond_rows
    from pdfe.solvers.plate.coupled_fracture import CoupledFractureSolver
    from pdfe.solvers.plate.pmb import PMBForce, critical_stretch
    from pdfe.solvers.plate.tractions import time_profile

    if case.geometry.fixed_x0:
        raise ValueError("material.G0 with method arlequin takes geometry.fixed_edge = 'none' (free edges, tractions)")
    if case.coupling.x_interface_right is not None:
        raise ValueError(
            f"coupling.x_interface_right = {case.coupling.x_interface_right} m (a PD band with FE on both sides) is "
            "offered by method schwarz only; method arlequin couples FE left of x_interface with PD right of it: "
            "leave it out"
        )
    m = assemble_fracture(case)
    free = np.ones(m.mass.size, dtype=bool)
    dt, cfg = case.time.dt, case.arlequin_cfg

    def dt_crit(kn: float) -> float:
        return critical_time_step_cached(m.mass, m.tangent(kn), free)

    dt_c = dt_crit(m.kappa_node)
    if dt > dt_c:
        scale = m.kappa_node / cfg.kappa
        k = m.kappa_node
        for _ in range(6):  # dt_crit ~ kappa^-1/2 in the penalty's regime
            k *= 0.98 * (dt_crit(k) / dt) ** 2
            if dt_crit(k) >= dt:
                break
        d0 = dt_crit(0.0)
        hint = (
            f"the largest stable arlequin.kappa for dt = {dt:.6g} s is about {k / scale:.3g}"
            if d0 >= dt and dt_crit(k) >= dt
            else f"no kappa is stable: the blend without penalty has dt_crit = {d0:.6g} s"
        )
        raise UnstableTimeStepError(
            f"arlequin plate (breaking): time.dt = {dt:.6g} s exceeds the critical time step {dt_c:.6g} s of the "
            f"blend at rest with arlequin.kappa = {cfg.kappa:.4g} ({m.kappa_node:.4g} N/m per coupled PD point); "
            f"choose time.dt <= {dt_c:.6g} s, or lower kappa: {hint}",
            dt,
            dt_c,
        )
    mat = case.material
    xp = m.x[m.n_fe :]
    rows = bond_rows(m.bonds, xp, m.c, m.volume)
    pmb = PMBForce(xp, rows, critical_stretch(mat.G0, mat.E, case.delta))
    S = m.select
    pmb_node = np.concatenate([-np.ones(m.n_fe, dtype=np.int64), np.arange(m.n_pd)])
    return CoupledFractureSolver(
        pmb=pmb,
        states=m.states,
        bond_weight=m.bonds.beta * m.volume,
        tie=S,
        react=sp.csr_matrix(S.T),
        linear=sp.csr_matrix(m.k_fe + m.kappa_node * m.k_pen_unit),
        pmb_node=pmb_node,
        kind="arlequin",
        name=name,
        x=m.x,
        mass=m.mass,
        stiffness=m.tangent(),
        dt=dt,
        dt_critical=dt_c,
        load=Load(m.f, time_profile(m.ramp)) if np.any(m.f) else None,
        subdomains={"fe": ("fe", np.arange(m.n_fe)), "pd": ("pd", m.n_fe + np.arange(m.n_pd))},
        coupling_zone=(m.x_lo, m.x_hi),
        config_digest=case_digest(case),
    )


__all__ = ["ArlequinFractureModel", "assemble_fracture", "build_arlequin_fracture", "overlap_band"]
