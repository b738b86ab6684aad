"""Graded PD-to-FE transition zone owned by the PD solver (issue 12; derivation in docs/transition.md).

``pd.transition_length = l`` (m) turns the PD lattice next to the coupling interface smoothly into
the FE lattice (a chain of nearest-neighbour springs) over a length l on the PD side; ``l = 0``
keeps today's sharp junction (the callers then never enter this module). SI units throughout.

Geometry. ``x_b`` (m) is the FE end of the zone: the material boundary between the FE part and the
PD part (Splice: x_P - dx/2; Schwarz PD subdomain: its coupling edge, half a cell right of the
last Gamma_1 node). The PD lattice keeps its nodes x_i (spacing dx) and masses rho A dx.

Bond weights. Every PD bond of length m dx with m >= 2 is scaled by

    s_b = S((x_mid,b - x_b - h0) / l),     h0 = (m_max - 1) dx / 2,

S a smooth profile from S(xi <= 0) = 0 to S(xi >= 1) = 1 (exactly), x_mid the bond's midpoint and
m_max the longest bond in cells (3 for delta = 3.015 dx). The offset h0 makes every bond that
crosses x_b (or would reach into the FE part) exactly zero: only nearest-neighbour springs touch
the FE end.

Nearest-neighbour springs. Cut c (between two neighbouring nodes, at x_c) must carry the
long-wave modulus E_t(x_c) A (N):

    k_1(c) dx + sum_{long bonds b crossing c} s_b k_b |xi_b| = E_t(x_c) A,
    E_t(x_c) = E - (E - E_eff) G((x_c - x_b) / l),   G(xi) = clip(xi, 0, 1),

E_eff the PD bar's long-wave modulus (E (1 - 2.475e-5) for delta = 3.015 dx with partial volumes)
and E the FE modulus: the zone bridges FE's E at x_b to PD's E_eff at x_b + l with a linear ramp
(the flattest possible: the uniform-strain residual per node is (E - E_eff) A eps dx / l). Since
s_b <= 1 and E_t >= E_eff when E > E_eff, k_1 >= the PD's own k_1 > 0.

Consequences (proved in docs/transition.md, measured in tests/solvers/couplings/test_transition.py): the stiffness
is symmetric with non-negative bond stiffnesses (central differences conserve the discrete
energy); under uniform strain the force on a node is the difference of the cut forces on its two
sides, (E_t(right) - E_t(left)) A eps, i.e. zero except the (E - E_eff) A eps dx / l of the modulus
ramp; u^T K u <= u^T K_NN(E) u (Cauchy-Schwarz on each long bond), so omega_max is at most the FE
chain's on the PD spacing and dt_crit >= dx / c. Cuts at x_c >= x_b + l + 2 h0 and every long
bond with x_mid >= x_b + h0 + l keep the PD values bit for bit.

Vectorised: loops only over a handful of neighbour offsets inside ``find_bonds``; nothing here
runs in a time step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.bar.pd import Bonds, find_bonds, long_wave_modulus, micromodulus

#: bond-fading profiles S(xi) on [0, 1]; the default is chosen by measurement (docs/transition.md)
PROFILES = ("cosine", "smoothstep3", "smoothstep5", "smoothstep7", "bump", "linear")
DEFAULT_PROFILE = "smoothstep5"
#: modulus ramps G(xi) from E (xi = 0) to E_eff (xi = 1)
MODULUS_RAMPS = ("linear", "profile")


def profile(xi: np.ndarray, kind: str = DEFAULT_PROFILE) -> np.ndarray:
    """Dimensionless profile S(xi): 0 for xi <= 0, 1 for xi >= 1 (both exactly), monotone in between.

    ``cosine``: (1 - cos pi xi) / 2 (C^1); ``smoothstep3``: 3 xi^2 - 2 xi^3 (C^1); ``smoothstep5``:
    10 xi^3 - 15 xi^4 + 6 xi^5 (C^2); ``smoothstep7``: 35 xi^4 - 84 xi^5 + 70 xi^6 - 20 xi^7 (C^3);
    ``bump``: f(xi) / (f(xi) + f(1 - xi)), f(t) = exp(-1/t) (C^infinity); ``linear``: xi (C^0).
    """
    xi = np.asarray(xi, dtype=float)
    t = np.clip(xi, 0.0, 1.0)
    if kind == "linear":
        s = t
    elif kind == "cosine":
        s = 0.5 - 0.5 * np.cos(np.pi * t)
    elif kind == "smoothstep3":
        s = t * t * (3.0 - 2.0 * t)
    elif kind == "smoothstep5":
        s = t**3 * (10.0 + t * (-15.0 + 6.0 * t))
    elif kind == "smoothstep7":
        s = t**4 * (35.0 + t * (-84.0 + t * (70.0 - 20.0 * t)))
    elif kind == "bump":
        with np.errstate(divide="ignore", over="ignore"):
            f0 = np.where(t > 0, np.exp(-1.0 / np.where(t > 0, t, 1.0)), 0.0)
            f1 = np.where(t < 1, np.exp(-1.0 / np.where(t < 1, 1.0 - t, 1.0)), 0.0)
        s = f0 / (f0 + f1)
    else:
        raise ValueError(f"pd.transition_profile = {kind!r} is not valid; valid: {', '.join(PROFILES)}")
    return np.where(xi <= 0.0, 0.0, np.where(xi >= 1.0, 1.0, s))


@dataclass(frozen=True)
class TransitionZone:
    """Where and how the PD lattice turns into the FE lattice (all lengths in m, moduli in Pa)."""

    x_b: float  # FE end of the zone (material boundary / coupling edge)
    length: float  # l
    dx: float  # PD spacing
    m_max: int  # longest bond in cells
    E: float  # FE modulus (the zone's modulus at x_b)
    E_eff: float  # PD long-wave modulus (the zone's modulus from x_b + l on)
    profile: str = DEFAULT_PROFILE
    modulus_ramp: str = "linear"

    @property
    def h0(self) -> float:
        """Midpoint offset (m) that zeroes every bond crossing x_b: (m_max - 1) dx / 2."""
        return 0.5 * (self.m_max - 1) * self.dx

    @property
    def x_pure(self) -> float:
        """Cuts at or right of this position (m) and all bonds right of it are the PD's, bit for bit."""
        return self.x_b + self.length + 2.0 * self.h0

    def bond_weight(self, x_mid: np.ndarray) -> np.ndarray:
        """Weight s_b in [0, 1] of long bonds (m >= 2) with midpoints ``x_mid`` (m)."""
        return profile((np.asarray(x_mid, dtype=float) - self.x_b - self.h0) / self.length, self.profile)

    def modulus_fraction(self, x_cut: np.ndarray) -> np.ndarray:
        """G in [0, 1] at cut positions (m): E_t = E - (E - E_eff) G; G = 0 at x_b, 1 from x_b + l on."""
        xi = (np.asarray(x_cut, dtype=float) - self.x_b) / self.length
        if self.modulus_ramp == "linear":
            return np.clip(xi, 0.0, 1.0)
        if self.modulus_ramp == "profile":
            return profile(xi, self.profile)
        raise ValueError(f"modulus_ramp = {self.modulus_ramp!r} is not valid; valid: {', '.join(MODULUS_RAMPS)}")

    def cut_modulus(self, x_cut: np.ndarray) -> np.ndarray:
        """Target long-wave modulus E_t (Pa) carried by the cuts at ``x_cut`` (m)."""
        return self.E - (self.E - self.E_eff) * self.modulus_fraction(x_cut)


def make_zone(
    x_b: float,
    length: float,
    dx: float,
    E: float,
    delta: float,
    partial_volumes: bool = True,
    profile_kind: str = DEFAULT_PROFILE,
    modulus_ramp: str = "linear",
) -> TransitionZone:
    """A :class:`TransitionZone` for a PD lattice of spacing ``dx`` (m) and horizon ``delta`` (m)."""
    if not length > 0 or not math.isfinite(length):
        raise ValueError(f"pd.transition_length = {length!r} m must be a positive finite length here")
    m_max = int(math.floor((delta + 0.5 * dx) / dx * (1 + 1e-12)))
    e_eff = long_wave_modulus(E, dx, delta, partial_volumes)
    profile(np.zeros(1), profile_kind)  # validates the name
    return TransitionZone(
        float(x_b), float(length), float(dx), max(m_max, 1), float(E), float(e_eff), profile_kind, modulus_ramp
    )


def bond_stiffness_values(bonds: Bonds, volume: float, c: float) -> np.ndarray:
    """PD bond stiffness k_b = c beta V^2 / |xi| (N/m) on a uniform lattice (beta_ij = beta_ji there)."""
    return c * bonds.beta_ij * volume * volume / bonds.length


def transition_bond_stiffness(x: np.ndarray, bonds: Bonds, zone: TransitionZone, A: float, c: float) -> np.ndarray:
    """Stiffness k_b' (N/m) of every bond of the lattice ``x`` (m) with the transition zone ``zone``.

    Long bonds (m >= 2 cells): k_b' = s_b k_b. Nearest-neighbour bond of cut q: k_1'(q) =
    (E_t(x_q) A - sum_{long b crossing q} s_b k_b |xi_b|) / |xi_1|. Bonds and cuts that are pure
    PD (s_b = 1; x_q >= x_pure) keep k_b = c beta V^2 / |xi| exactly as the PD assembly computes
    it, so untouched rows stay bitwise the PD's; in the full-FE limit (s_b = 0, E_t = E) the
    springs are E A / |xi| exactly as the FE assembly computes them. ``x`` must be a uniform
    lattice of spacing zone.dx in array order, ``bonds`` from :func:`solvers.bar.pd.find_bonds` on it.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    dx = zone.dx
    cells = np.rint(bonds.length / dx).astype(np.int64)
    if np.any(bonds.j - bonds.i != cells):
        raise ValueError("transition zone: the PD nodes must form a uniform lattice in array order")
    k = bond_stiffness_values(bonds, A * dx, c)
    mid = 0.5 * (x[bonds.i] + x[bonds.j])
    is_long = cells >= 2
    k_new = k.copy()
    s = zone.bond_weight(mid[is_long])
    k_new[is_long] = np.where(s == 1.0, k[is_long], s * k[is_long])
    # sum over the long bonds crossing each cut (cut q between nodes q and q+1) of k_b' |xi_b| (N)
    load = (k_new * bonds.length)[is_long]
    acc = np.bincount(bonds.i[is_long], weights=load, minlength=n + 1) - np.bincount(
        bonds.j[is_long], weights=load, minlength=n + 1
    )
    carried = np.cumsum(acc)[: n - 1]
    nn = np.flatnonzero(cells == 1)
    q = bonds.i[nn]
    x_cut = 0.5 * (x[q] + x[q + 1])
    k1_new = (zone.cut_modulus(x_cut) * A - carried[q]) / bonds.length[nn]
    touched = x_cut < zone.x_pure - 1e-9 * dx
    k_new[nn] = np.where(touched, k1_new, k[nn])
    return k_new


def assemble_bonds(bonds: Bonds, k: np.ndarray, n: int) -> sp.csr_matrix:
    """Symmetric stiffness (N/m) of bonds with stiffnesses ``k`` (N/m),
    laid out as :func:`solvers.bar.pd.bond_stiffness`."""
    i, j = bonds.i, bonds.j
    rows = np.concatenate([i, i, j, j])
    cols = np.concatenate([i, j, j, i])
    vals = np.concatenate([k, -k, k, -k])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def transition_stiffness(
    x: np.ndarray,
    dx: float,
    E: float,
    A: float,
    delta: float,
    zone: TransitionZone,
    partial_volumes: bool = True,
) -> sp.csr_matrix:
    """Stiffness (N/m) of the PD lattice ``x`` (m) with the transition zone ``zone``: symmetric, bonds >= 0.

    Rows of nodes right of the zone are bitwise the PD's (same values, same assembly order);
    bonds of weight 0 are dropped from the pattern.
    """
    x = np.asarray(x, dtype=float)
    bonds = find_bonds(x, np.full(x.size, dx), delta, partial_volumes)
    k = transition_bond_stiffness(x, bonds, zone, A, micromodulus(E, A, delta))
    if np.any(k < 0):
        bad = int(np.argmin(k))
        raise ValueError(
            f"transition zone: bond {bonds.i[bad]}-{bonds.j[bad]} at x = {x[bonds.i[bad]]:.6g} m would get a negative "
            f"stiffness {k[bad]:.3g} N/m (E_eff = {zone.E_eff:.6g} Pa, E = {zone.E:.6g} Pa); "
            "lengthen pd.transition_length"
        )
    keep = k > 0
    kept = Bonds(bonds.i[keep], bonds.j[keep], bonds.length[keep], bonds.beta_ij[keep], bonds.beta_ji[keep])
    return assemble_bonds(kept, k[keep], x.size)


def zone_of_case(case, x_b: float, modulus_ramp: str = "linear") -> TransitionZone:
    """The transition zone of ``case`` (``pd.transition_length``, ``pd.transition_profile``) starting at ``x_b`` (m)."""
    return make_zone(
        x_b,
        case.pd.transition_length,
        case.pd_dx,
        case.material.E,
        case.delta,
        case.pd.partial_volumes,
        case.pd.transition_profile,
        modulus_ramp,
    )


def check_zone_fits(case, zone: TransitionZone, x_last: float, where: str) -> None:
    """Refuse a zone whose pure-PD end x_pure + delta lies beyond the last PD node ``x_last`` (m)."""
    if zone.x_pure + case.delta > x_last + 1e-9 * case.geometry.L:
        raise ValueError(
            f"{where}: pd.transition_length = {case.pd.transition_length} m does not fit: "
            f"the zone from x = {zone.x_b:.6g} m needs PD nodes up to x = {zone.x_pure + case.delta:.6g} m "
            f"but the PD part ends at {x_last:.6g} m; "
            f"shorten it to at most {x_last - zone.x_b - 2 * zone.h0 - case.delta:.6g} m"
        )


def coupling_zone_end(case, x_b: float) -> float:
    """Right end (m) of the coupling zone with a transition starting at ``x_b``: x_b + l + 2 h0 + delta.

    PD nodes right of it have stiffness rows bitwise equal to the PD reference's; the metrics
    measure R there (SPEC: 'PD nodes to the right of the coupling zone').
    """
    return zone_of_case(case, x_b).x_pure + case.delta


# -- the two users --------------------------------------------------------------------------------
def schwarz_pd_stiffness(case, x: np.ndarray, edge_node: int) -> sp.csr_matrix:
    """Stiffness (N/m) of the Schwarz PD subdomain on nodes ``x`` (m) with the zone at its coupling edge.

    ``edge_node`` is the index of the last Gamma_1 node (the last node prescribed from FE); the
    zone starts half a cell to its right, so the first free PD node is tied to Gamma_1 by one
    spring E A / dx, as an FE element would be.
    """
    x_b = float(x[edge_node]) + 0.5 * case.pd_dx
    zone = zone_of_case(case, x_b)
    check_zone_fits(case, zone, float(x[-1]), "Schwarz PD subdomain")
    return transition_stiffness(
        x, case.pd_dx, case.material.E, case.geometry.A, case.delta, zone, case.pd.partial_volumes
    )


def splice_matrices_with_zone(case, lay, E_fe: float | None = None) -> tuple[np.ndarray, sp.csr_matrix]:
    """Lumped mass (kg) and symmetric stiffness (N/m) of Splice with the transition zone on its PD part.

    Node order and masses as :func:`solvers.couplings.splice.splice_matrices` (``lay`` its layout). No PD
    bond reaches an FE node (their weights are zero), so ``splice.variant`` and
    ``splice.fe_volume`` do not matter: the coupled element E A / h_c joins x_F and x_P and acts
    on both rows, like any FE element. ``E_fe`` (Pa): the FE part's modulus (its elements, the coupled
    element and the zone's FE end) when not the case's E (an experiment of
    :mod:`pdfe.reproduction.transition_experiments`).
    """
    from pdfe.solvers.bar.fe import fe_bar_matrices

    E, A, rho = case.material.E, case.geometry.A, case.material.rho
    n_fe, n_pd = lay.n_fe, lay.x_pd.size
    F = n_fe - 1
    zone = zone_of_case(case, lay.x_b)
    if E_fe is None:
        E_fe = E
    else:
        zone = replace(zone, E=E_fe)
    check_zone_fits(case, zone, float(lay.x_pd[-1]), "splice")
    m_fe, k_fe = fe_bar_matrices(lay.x_fe, E_fe, A, rho)
    m_fe[F] = rho * A * (lay.trib_hi[F] - lay.trib_lo[F])
    m_pd = np.full(n_pd, rho * A * lay.dx_pd)
    k_pp = transition_stiffness(lay.x_pd, lay.dx_pd, E, A, lay.delta, zone, case.pd.partial_volumes)
    kc = E_fe * A / lay.h_c
    k_fe = k_fe + sp.csr_matrix(([kc], ([F], [F])), shape=(n_fe, n_fe))
    k_pp = k_pp + sp.csr_matrix(([kc], ([0], [0])), shape=(n_pd, n_pd))
    k_fp = sp.csr_matrix(([-kc], ([F], [0])), shape=(n_fe, n_pd))
    K = sp.bmat([[k_fe, k_fp], [k_fp.T, k_pp]], format="csr")
    K.eliminate_zeros()
    return np.concatenate([m_fe, m_pd]), K
