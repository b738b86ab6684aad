"""Splice of a breaking plate (``material.G0``): FE left of x_I, PD with PMB bonds right of it, bonded across.

The elastic plate splice (``solvers.couplings.plate_splice``, docs/splice.md) on a fracture case's geometry
(origin, free edges, edge tractions, the notch; docs/fracture.md, "Arlequin and Splice with breaking bonds"):

* interface x_I: the FE column x0 + k fe.dx nearest ``coupling.x_interface``; on the cell-centred PD grid
  (``pd.grid = "cells"``, fe.dx a whole number of pd.dx) it is a face of the PD cells, so the FE elements tile
  [x0, x_I] and the PD cells [x_I, x0 + Lx]: FE and PD masses and tractions each cover their own part;
* FE part (``solvers.couplings.notched_fe``): quads on [x0, x_I], the notch's nodes split;
* PD part: the lattice nodes x > x_I; the lattice points x_I - P dx < x < x_I (P the columns a horizon reaches)
  are **virtual**: their displacement is the FE field's there, u_v = N_v u_FE (bilinear shape functions; a point
  beside the notch takes the copy on its side). Every bond with a real PD end is kept, as in full PD;
* the symmetric form (``splice.variant = "symmetric"``): each PD-virtual bond's reaction acts on the FE nodes
  through N_v^T, so M a = f_ext - K_FE u + T^T f_PMB(T u), T = [N_v; S], conserves the discrete energy as full
  PD does (ghost forces on the FE nodes within delta of x_I, as on the bar). The paper's non-symmetric form needs
  FE nodes that are PD nodes (the coupled strip's corners) and the cell-centred grid has none; it is refused;
* **bonds to virtual points never break** (no-fail): the FE field cannot open a crack, so a broken bond to it
  would be damage without a crack; bonds crossing a pre-existing crack are broken at t = 0 (virtual ones too).
  Damage the load makes within ``schwarz.damage_margin`` of the coupling zone (x_I - delta, x_I + delta) stops
  the run (``damage_at_interface``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.plate.pd import PlateBonds, dofs_of, find_bonds, micromodulus, stiffness_matrix
from pdfe.solvers.plate.pmb import BROKEN, NO_FAIL


@dataclass
class SpliceFractureModel:
    """Global nodes: the FE nodes (split copies included), then the real PD nodes; dofs interleaved. The PMB's
    nodes ``lattice`` [n_v + n_pd, 2] (m): the virtual points, then the PD nodes; ``tie`` T ([2 (n_v + n_pd), dofs]);
    ``k_fe`` (N/m), ``mass`` (kg per dof), ``bonds`` / ``states`` among the lattice, ``f`` (N per dof)."""

    x: np.ndarray
    n_fe: int
    n_virtual: int
    x_I: float
    lattice: np.ndarray
    tie: sp.csr_matrix
    mass: np.ndarray
    k_fe: sp.csr_matrix
    bonds: PlateBonds
    states: np.ndarray
    c: float
    volume: float
    delta: float
    f: np.ndarray
    ramp: float

    @property
    def n_pd(self) -> int:
        return int(self.x.shape[0] - self.n_fe)

    def tangent(self) -> sp.csr_matrix:
        """K_FE + T^T K_bonds T (N/m): the operator at rest (symmetric)."""
        intact = self.bonds.subset((self.states & BROKEN) == 0)
        k = stiffness_matrix(intact, self.c, self.volume, self.lattice.shape[0])
        return sp.csr_matrix(self.k_fe + self.tie.T @ k @ self.tie)


def assemble_fracture(case) -> SpliceFractureModel:
    """The spliced breaking plate of a fracture case (module docstring)."""
    from pdfe.solvers.couplings.notched_fe import notched_fe
    from pdfe.solvers.couplings.plate_arlequin_fracture import _pd_tractions
    from pdfe.solvers.plate.cracks import crossing_bonds
    from pdfe.solvers.plate.fracture_case import crack_segments, no_fail_nodes, plate_grid

    g, mat, pd = case.geometry, case.material, case.pd
    variant = case.splice_cfg.variant
    if variant != "symmetric":
        raise ValueError(
            f"splice.variant = {variant!r} with material.G0: the breaking splice is the symmetric one (valid: "
            "'symmetric'): the non-symmetric form's coupled strip needs FE nodes that are PD nodes, which the "
            "cell-centred PD grid does not have, and it does not conserve the energy the fracture balance needs"
        )
    dx, dxf, h, delta = pd.dx, case.fe.dx, g.h, case.delta
    ratio = dxf / dx
    if pd.grid != "cells" or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(
            f"method splice with material.G0 takes the cell-centred PD grid (pd.grid = 'cells', given {pd.grid!r}) "
            f"and fe.dx a whole multiple of pd.dx (given fe.dx / pd.dx = {ratio:.6g}): the FE columns are then PD cell "
            "faces"
        )
    x_I = g.x0 + round((case.coupling.x_interface - g.x0) / dxf) * dxf
    P = int(np.floor(pd.horizon_factor + 0.5 + 1e-9))  # columns a horizon reaches (delta + dx/2)
    if x_I - g.x0 < 2 * dxf + P * dx or g.x0 + g.Lx - x_I < 2 * delta + dx:
        raise ValueError(
            f"splice: coupling.x_interface = {case.coupling.x_interface} m (x_I = {x_I:.6g} m on an FE column) leaves "
            f"no room for the FE part (2 elements of fe.dx = {dxf} m and the horizon) or for the PD part (2 delta) "
            f"inside [{g.x0}, {g.x0 + g.Lx}] m; valid: about [{g.x0 + 2 * dxf + P * dx:.6g}, "
            f"{g.x0 + g.Lx - 2 * delta - dx:.6g}] m"
        )
    fe = notched_fe(case, x_I)
    tol = 1e-9 * dx
    xall = plate_grid(case)
    lat = xall[xall[:, 0] > x_I - P * dx - tol]
    n_v = int(np.count_nonzero(lat[:, 0] < x_I))
    if not np.all(lat[:n_v, 0] < x_I) or not np.all(lat[n_v:, 0] > x_I):
        raise RuntimeError("splice: the lattice's virtual points must come first (the grid's column order)")
    xp = lat[n_v:]
    n_pd, n_fe = xp.shape[0], fe.n
    bonds = find_bonds(lat, dx, delta, None, pd.partial_areas)
    bonds = bonds.subset((bonds.i >= n_v) | (bonds.j >= n_v))  # at least one real PD end
    states = np.zeros(bonds.n, dtype=np.uint8)
    segments = crack_segments(case)
    if segments:
        states[crossing_bonds(lat, bonds.i, bonds.j, segments)] |= BROKEN
    nofail = np.zeros(lat.shape[0], dtype=bool)
    nofail[:n_v] = True  # bonds to the FE field never break
    nofail[n_v + no_fail_nodes(case, xp)] = True
    states[nofail[bonds.i] | nofail[bonds.j]] |= NO_FAIL
    n_glob = 2 * (n_fe + n_pd)
    Nv = fe.interpolation(lat[:n_v])
    Nv = sp.csr_matrix(sp.hstack([Nv, sp.csr_matrix((2 * n_v, 2 * n_pd))]))
    d = dofs_of(n_fe + np.arange(n_pd))
    S = sp.csr_matrix((np.ones(d.size), (np.arange(d.size), d)), shape=(d.size, n_glob))
    T = sp.csr_matrix(sp.vstack([Nv, S]))
    V = h * dx * dx
    f_fe, ramp = fe.traction_force(case)
    f_pd = _pd_tractions(case, xp, np.ones(n_pd))
    k_fe = sp.csr_matrix(sp.block_diag([fe.stiffness, sp.csr_matrix((2 * n_pd, 2 * n_pd))], format="csr"))
    return SpliceFractureModel(
        x=np.vstack([fe.x, xp]),
        n_fe=n_fe,
        n_virtual=n_v,
        x_I=float(x_I),
        lattice=lat,
        tie=T,
        mass=np.concatenate([fe.mass, np.full(2 * n_pd, mat.rho * V)]),
        k_fe=k_fe,
        bonds=bonds,
        states=states,
        c=micromodulus(mat.E, h, delta),
        volume=V,
        delta=float(delta),
        f=np.concatenate([f_fe, f_pd]),
        ramp=ramp,
    )


def build_splice_fracture(case, name: str = "splice-symmetric"):
    """The breaking spliced plate solver of a fracture case (kind ``splice``): free edges, the tractions, the damage
    and fracture fields of a breaking solver, coupling zone (x_I - delta, x_I + delta) (m). The critical step is the
    operator's at rest (cached eigen-solve); a time.dt above it is refused."""
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.integrators.dt_cache import critical_time_step_cached
    from pdfe.solvers.integrators.lumped import Load
    from pdfe.solvers.plate.bond_rows import bond_rows
    from pdfe.solvers.plate.coupled_fracture import CoupledFractureSolver
    from pdfe.solvers.plate.pmb import PMBForce, critical_stretch
    from pdfe.solvers.plate.tractions import time_profile

    if case.geometry.fixed_x0:
        raise ValueError("material.G0 with method splice takes geometry.fixed_edge = 'none' (free edges, tractions)")
    if case.coupling.x_interface_right is not None:
        raise ValueError(
            f"coupling.x_interface_right = {case.coupling.x_interface_right} m (a PD band with FE on both sides) is "
            "offered by method schwarz only; method splice couples FE left of x_interface with PD right of it: "
            "leave it out"
        )
    m = assemble_fracture(case)
    k = m.tangent()
    dt_c = critical_time_step_cached(m.mass, k, np.ones(m.mass.size, dtype=bool))
    mat = case.material
    rows = bond_rows(m.bonds, m.lattice, m.c, m.volume)
    pmb = PMBForce(m.lattice, rows, critical_stretch(mat.G0, mat.E, case.delta))
    pmb_node = np.concatenate([-np.ones(m.n_fe, dtype=np.int64), m.n_virtual + np.arange(m.n_pd)])
    return CoupledFractureSolver(
        pmb=pmb,
        states=m.states,
        bond_weight=m.bonds.beta * m.volume,
        tie=m.tie,
        react=sp.csr_matrix(m.tie.T),
        linear=m.k_fe,
        pmb_node=pmb_node,
        kind="splice",
        name=name,
        x=m.x,
        mass=m.mass,
        stiffness=k,
        dt=case.time.dt,
        dt_critical=dt_c,
        load=Load(m.f, time_profile(m.ramp)) if np.any(m.f) else None,
        subdomains={"fe": ("fe", np.arange(m.n_fe)), "pd": ("pd", m.n_fe + np.arange(m.n_pd))},
        coupling_zone=(m.x_I - m.delta, m.x_I + m.delta),
        config_digest=case_digest(case),
    )
