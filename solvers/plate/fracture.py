"""Dynamic brittle fracture of the PD plate: the PMB plate as a solver whose broken bonds are state.

:class:`FractureSolver` is the explicit central-difference (velocity Verlet) step of
:class:`~pdfe.solvers.integrators.explicit_force.ExplicitForceSolver` with the PMB force of
:mod:`pdfe.solvers.plate.pmb`. Breaking is part of the trial: ``step()`` evaluates the force at
u_{n+1} from the *committed* bond states, writes the states after breaking into a trial
copy, and ``commit()`` makes them the committed ones (``rollback()`` drops them, so a rolled-back
trial leaves no bond broken and a step redone is bitwise the same). A bond breaking in step n+1
carries no force at t_{n+1} already (as in PDMATLAB2D: break, then compute the force).

Committed state beyond u, v, a: the broken-bond mask, the energy dissipated by breaking so far (J,
the sum over broken bonds of their stored energy w l s^2 / 2 at the evaluation they broke in) and
the number of bonds broken by the load (pre-notch bonds not counted). ``export_state`` carries them
as float64 arrays (``"bonds"``: 1.0 per broken bond in :class:`~pdfe.solvers.plate.pd.PlateBonds`
order, ``"fracture"``: [dissipated J, broken count]); ``save_checkpoint`` / ``restore_checkpoint``
likewise: a resumed run is bitwise the uninterrupted one. The strain energy is that of the intact
bonds. Output layers do not depend on the step's input data (explicit), as for the linear plate.

:func:`build_fracture_plate` builds one from nodes, material, notches, no-fail nodes and edge
tractions (no case file); :func:`cell_centred_grid` gives the benchmark's grid and
:func:`lattice_critical_time_step` the critical step of the lattice's tangent at rest.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from pdfe.protocols.lifecycle import CallOrderError
from pdfe.solvers.integrators.explicit_force import ExplicitForceSolver
from pdfe.solvers.plate.bond_rows import bond_rows
from pdfe.solvers.plate.cracks import Segment, crossing_bonds, damage
from pdfe.solvers.plate.pd import find_bonds, micromodulus, pd_dispersion
from pdfe.solvers.plate.pmb import BROKEN, NO_FAIL, PMBForce, critical_stretch
from pdfe.solvers.plate.tractions import EdgeTraction, traction_load


class FractureSolver(ExplicitForceSolver):
    """Velocity Verlet on M a = f_ext + f_PMB(u, broken bonds) with breaking as committed state.

    Parameters beyond :class:`~pdfe.solvers.integrators.lumped.LumpedLinearSolver`'s (``stiffness``
    is not used by the step: an empty matrix by default, give ``dt_critical``): ``pmb`` the force
    (:class:`~pdfe.solvers.plate.pmb.PMBForce`), ``states`` the initial bond states (uint8 [nb]:
    pre-notch bonds broken, no-fail bits), ``bond_weight`` beta V (m^3) per bond for the damage.
    """

    def __init__(self, *, pmb: PMBForce, states: np.ndarray, bond_weight: np.ndarray, **kw):
        rows = pmb.rows
        if np.shape(states) != (rows.n_bonds,) or np.shape(bond_weight) != (rows.n_bonds,):
            raise ValueError(f"states and bond_weight must be [{rows.n_bonds}] (one per bond)")
        self.pmb, self.rows = pmb, rows
        self._no_fail = np.asarray(states, dtype=np.uint8) & NO_FAIL
        self._st_c = np.ascontiguousarray(states, dtype=np.uint8).copy()
        self._st_tr = self._st_c.copy()
        self.bond_weight = np.asarray(bond_weight, dtype=float)
        self._notch = (self._st_c & BROKEN) != 0  # broken at t = 0: the pre-notch
        self._notch.flags.writeable = False  # handed out as notched_mask
        self.notched = int(np.count_nonzero(self._notch))
        self._weight_sum = None  # beta V summed over every node's bonds (m^3), on first use
        self._diss_c = self._diss_tr = 0.0
        self._nbr_c = self._nbr_tr = 0
        self._frac_rows: list[tuple[int, float, int]] = []
        self._frac_ckpt = None
        n = rows.n_nodes * pmb.dim
        kw.setdefault("stiffness", sp.csr_matrix((n, n)))
        super().__init__(force=self.pmb_force, **kw)

    # -- the step's force --------------------------------------------------------------------
    def pmb_force(self, u: np.ndarray) -> np.ndarray:
        """PMB forces (N, flat) at displacement u (m, flat) with the committed bonds, breaking nothing."""
        f = np.empty(u.size)
        self.pmb.evaluate(np.ascontiguousarray(u, dtype=float), self._st_c, self._st_c.copy(), f)
        return f

    def _accel(self, s, interior_done: bool = False) -> None:
        """a = M^-1 (f_ext + f_PMB(u)) (m/s^2) on free dofs; breaking into the trial states (the committed
        ones at construction), the strain energy (J) of the bonds intact after it."""
        trial = s is self._tr
        out = self._st_tr if trial else self._st_c
        if self._f_int is None:
            self._f_int = np.empty(s.u.size)
        e, d, b = self._force_into(s.u, out, self._f_int)
        if trial:
            self._diss_tr, self._nbr_tr = self._diss_c + d, self._nbr_c + b
        else:
            self._diss_c, self._nbr_c = self._diss_c + d, self._nbr_c + b
        np.negative(self._f_int, out=self._f)
        s.strain = e
        if self.f_ext is not None:
            np.subtract(self._f, self.f_ext, out=self._f)
        np.multiply(self._f, self._neg_inv_m, out=s.a)

    def _force_into(self, u: np.ndarray, st_out: np.ndarray, f: np.ndarray) -> tuple[float, float, int]:
        """f_PMB(u) (N) into ``f`` from the committed bond states, the states after breaking into ``st_out``:
        (strain J of the bonds intact after it, dissipated J, bonds broken). A solver whose force has more than the
        PMB's (a coupling's linear part, maps to the PMB's nodes) overrides this, not :meth:`_accel`."""
        return self.pmb.evaluate(u, self._st_c, st_out, f)

    # -- lifecycle: the states go with the step ----------------------------------------------
    def commit(self) -> None:
        if not self._trial:
            raise CallOrderError(f"{self.name}: commit() without a trial step: call step() first")
        self._st_c, self._st_tr = self._st_tr, self._st_c
        self._diss_c, self._nbr_c = self._diss_tr, self._nbr_tr
        super().commit()

    def _record(self) -> None:
        super()._record()
        self._frac_rows.append((self.step_index, self._diss_c, self._nbr_c))

    def save_checkpoint(self) -> None:
        super().save_checkpoint()
        self._frac_ckpt = (self._st_c.copy(), self._diss_c, self._nbr_c, len(self._frac_rows))

    def restore_checkpoint(self) -> None:
        if self._frac_ckpt is None:
            raise CallOrderError(f"{self.name}: restore_checkpoint() needs save_checkpoint() first")
        super().restore_checkpoint()
        st, self._diss_c, self._nbr_c, rows = self._frac_ckpt
        self._st_c[:] = st
        del self._frac_rows[rows:]

    def export_state(self) -> dict[str, np.ndarray]:
        out = super().export_state()
        out["bonds"] = self.broken().astype(np.float64)
        out["fracture"] = np.array([self._diss_c, float(self._nbr_c)])
        return out

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        return {**super().state_shapes(), "bonds": (self.rows.n_bonds,), "fracture": (2,)}

    def check_state(self, state: dict[str, np.ndarray]) -> int:
        step = super().check_state(state)  # every array there, shapes, finite, the step
        bonds, frac = np.asarray(state["bonds"]), np.asarray(state["fracture"])
        if not np.all((bonds == 0.0) | (bonds == 1.0)):
            raise ValueError(f"{self.name}: state array 'bonds' must hold 0.0 (intact) or 1.0 (broken) per bond")
        if not (frac[0] >= 0 and 0 <= frac[1] <= bonds.size and frac[1] == int(frac[1])):
            raise ValueError(
                f"{self.name}: state array 'fracture' must be [dissipated J >= 0, whole count 0..{bonds.size}]"
            )
        return step

    def import_state(self, state: dict[str, np.ndarray]) -> None:
        self.check_state(state)
        bonds, frac = np.asarray(state["bonds"]), np.asarray(state["fracture"])
        keep = (self._st_c.copy(), self._diss_c, self._nbr_c, list(self._frac_rows))
        self._st_c[:] = self._no_fail | (bonds == 1.0).astype(np.uint8)
        self._diss_c, self._nbr_c = float(frac[0]), int(frac[1])
        self._frac_rows = []
        try:
            super().import_state(state)
        except Exception:
            self._st_c[:], self._diss_c, self._nbr_c, self._frac_rows = keep
            raise
        self._frac_ckpt = None

    # -- what fracture adds to the output -----------------------------------------------------
    def fields(self) -> dict[str, np.ndarray]:
        """The committed fields (``x``, ``u``, ``v``, ``a`` [n, 2]) and what breaking adds: ``damage`` [n]
        (phi, -) and ``fracture`` [3]: bonds broken by the load, the energy they stored at breaking (J),
        their nominal energy w(s0) (J) (docs/protocol.md, "Fields of a breaking solver")."""
        out = super().fields()
        out["damage"] = self.damage()
        frac = self.fracture_energies()
        out["fracture"] = np.array([frac["broken_bonds"], frac["dissipated"], self.nominal_fracture_energy()])
        return out

    def energies(self) -> dict[str, float]:
        """Committed energies (J): ``kinetic``, ``strain`` (intact bonds), ``total``, and ``fracture`` (the
        energy the broken bonds stored at breaking)."""
        out = super().energies()
        out["fracture"] = self._diss_c
        return out

    def broken(self) -> np.ndarray:
        """Boolean mask [nb] of the committed broken bonds (PlateBonds order; pre-notch bonds included)."""
        return (self._st_c & BROKEN) != 0

    @property
    def notched_mask(self) -> np.ndarray:
        """Boolean mask [nb] of the pre-notch bonds (PlateBonds order): those broken at construction, before any
        load. Read-only and fixed for the solver's life; ``broken() & ~notched_mask`` are the bonds the load broke."""
        return self._notch

    def damage(self) -> np.ndarray:
        """phi (-) per node of the committed state, weights beta V (:func:`pdfe.solvers.plate.cracks.damage`),
        computed as (weight of the broken bonds) / (weight of all bonds): a sum over the broken bonds only."""
        n = self.rows.n_nodes
        if self._weight_sum is None:
            i = self.rows.i()
            self._weight_sum = damage(i, self.rows.j, self.bond_weight, np.zeros(i.size, dtype=bool), n, total=True)
        p = np.flatnonzero(self._st_c & BROKEN)
        i = np.searchsorted(self.rows.fptr, p, side="right") - 1
        w = self.bond_weight[p]
        lost = np.bincount(i, w, n) + np.bincount(self.rows.j[p], w, n)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.clip(np.where(self._weight_sum > 0, lost / self._weight_sum, 0.0), 0.0, 1.0)

    def fracture_energies(self) -> dict[str, float]:
        """Committed ``dissipated`` energy (J) and ``broken_bonds`` (bonds broken by the load; pre-notch excluded)."""
        return {"dissipated": self._diss_c, "broken_bonds": float(self._nbr_c)}

    def nominal_fracture_energy(self, s0: float | None = None) -> float:
        """sum over bonds broken by the load of w l s0^2 / 2 (J): their energy at exactly s = s0 (the
        continuum's count, without the overshoot of the step they broke in)."""
        s0 = self.pmb.s0 if s0 is None else s0
        by_load = self.broken() & ~self.notched_mask
        return float(np.sum(0.5 * self.rows.weight[by_load] * self.rows.length[by_load]) * s0 * s0)

    def fracture_history(self, first_row: int = 0) -> dict[str, np.ndarray]:
        """Per commit from step ``first_row`` on: ``step``, ``dissipated`` (J), ``broken_bonds``."""
        rows = [r for r in self._frac_rows if r[0] >= first_row]
        a = np.array(rows, dtype=float).reshape(-1, 3)
        return {"step": a[:, 0].astype(np.int64), "dissipated": a[:, 1], "broken_bonds": a[:, 2]}


# ----------------------------------------------------------------------------------------------
# building one
# ----------------------------------------------------------------------------------------------
def cell_centred_grid(x_range: tuple[float, float], y_range: tuple[float, float], dx: float) -> np.ndarray:
    """Nodes (m) [nx ny, 2] at the centres of the dx cells of the rectangle: x = x_c + (i + 1/2 - nx/2) dx
    (x_c the centre), so the grid is exactly symmetric about the centre lines; node = i * ny + j."""
    out = []
    for lo, hi in (x_range, y_range):
        n = int(round((hi - lo) / dx))
        if n < 1 or abs(n * dx - (hi - lo)) > 1e-9 * (hi - lo):
            raise ValueError(f"[{lo}, {hi}] m is not a whole number of cells of {dx} m")
        out.append(0.5 * (lo + hi) + (np.arange(n) + 0.5 - 0.5 * n) * dx)
    gx, gy = np.meshgrid(out[0], out[1], indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()])


@functools.lru_cache(maxsize=32)
def lattice_critical_time_step(
    E: float, rho: float, h: float, dx: float, m: float, partial_areas: bool = True
) -> float:
    """2 / omega_max (s) of the infinite lattice with the linearised PMB law at rest (the plate's K):
    the largest stable central-difference step of any plate cut from it (removing bonds or nodes
    lowers omega_max). omega_max from a 61 x 61 scan of k in [0, pi/dx]^2, refined by Nelder-Mead
    (0.1-0.3 s; cached per argument set)."""
    from scipy.optimize import minimize

    def omega(k: np.ndarray) -> float:
        return float(pd_dispersion(np.atleast_2d(k), E, rho, h, dx, m, partial_areas)[0, -1])

    k1 = np.linspace(0.0, np.pi / dx, 61)
    grid = np.array(np.meshgrid(k1, k1, indexing="ij")).reshape(2, -1).T
    w = pd_dispersion(grid, E, rho, h, dx, m, partial_areas)[:, -1]
    best = float(w.max())
    for start in grid[np.argsort(-w)[:3]]:
        opts = {"xatol": 1e-6 / dx, "fatol": 1e-12 * best}
        res = minimize(lambda k: -omega(k), start, method="Nelder-Mead", options=opts)
        best = max(best, -float(res.fun))
    return 2.0 / best


def build_fracture_plate(
    x: np.ndarray,
    dx: float,
    h: float,
    E: float,
    rho: float,
    G0: float,
    m: float,
    notches: Sequence[Segment] = (),
    no_fail: np.ndarray | None = None,
    tractions: Sequence[EdgeTraction] = (),
    *,
    dt: float,
    partial_areas: bool = True,
    s0: float | None = None,
    backend: str = "auto",
    threads: int | None = None,
    name: str = "pd-fracture",
    dt_critical: float | None = None,
    **solver_kw,
) -> FractureSolver:
    """A PMB plate solver on the 2D grid nodes ``x`` [n, 2] (m) of spacing ``dx`` (m).

    Thickness ``h`` (m), Young's modulus ``E`` (Pa), density ``rho`` (kg/m^3), fracture energy ``G0``
    (J/m^2; ``math.inf``: nothing breaks), horizon ``m dx`` (m); partial areas as the linear plate
    (:func:`pdfe.solvers.plate.pd.find_bonds`), micromodulus c = 9E/(pi h delta^3), s0 =
    sqrt(4 pi G0 / (9 E delta)) unless ``s0`` is given. ``notches``: segments whose crossing bonds
    are broken at t = 0 (:func:`pdfe.solvers.plate.cracks.crossing_bonds`); ``no_fail``: node indices
    (or a boolean mask) whose bonds never break; ``tractions``: edge tractions
    (:mod:`pdfe.solvers.plate.tractions`). ``dt`` (s) is checked against ``dt_critical``
    (default :func:`lattice_critical_time_step`). ``backend``, ``threads``: those of
    :class:`~pdfe.solvers.plate.pmb.PMBForce`.
    Other keywords go to the solver (``fixed``, ``drive``, ``u0``, ``v0``, ``layers``, ``probes``, ...).
    """
    x = np.ascontiguousarray(x, dtype=float)
    n, dim = x.shape
    if dim != 2:
        raise ValueError(f"the fracture plate is 2D; x has dim = {dim}")
    delta = m * dx
    bonds = find_bonds(x, dx, delta, None, partial_areas)
    c = micromodulus(E, h, delta)
    V = h * dx * dx
    rows = bond_rows(bonds, x, c, V)
    if s0 is None:
        s0 = math.inf if math.isinf(G0) else critical_stretch(G0, E, delta)
    pair_state = np.zeros(bonds.n, dtype=np.uint8)
    notched = crossing_bonds(x, bonds.i, bonds.j, notches) if len(notches) else np.zeros(bonds.n, dtype=bool)
    pair_state[notched] |= BROKEN
    if no_fail is not None:
        mask = np.zeros(n, dtype=bool)
        mask[np.asarray(no_fail)] = True
        pair_state[mask[bonds.i] | mask[bonds.j]] |= NO_FAIL
    pmb = PMBForce(x, rows, s0, backend, threads)
    if dt_critical is None:
        dt_critical = lattice_critical_time_step(E, rho, h, dx, m, partial_areas)
    return FractureSolver(
        pmb=pmb,
        states=pair_state,
        bond_weight=bonds.beta * V,
        kind="pd",
        name=name,
        x=x,
        mass=np.full(n * dim, rho * V),
        dt=dt,
        dt_critical=dt_critical,
        load=traction_load(x, dx, h, tractions),
        subdomains={"pd": ("pd", np.arange(n))},
        **solver_kw,
    )
