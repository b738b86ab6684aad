"""The graded FE-PD junction of a breaking plate (``material.G0``): FE left of x_a, PD with breaking bonds right of it.

The straight-interface graded zone of :mod:`pdfe.solvers.couplings.plate_junction` on a fracture case's own
PD lattice (``solvers.plate.fracture_case.plate_grid``: cell-centred, nodes at (x0 + (i + 1/2) dx, y0 + (j + 1/2) dx)),
with free edges, pre-existing cracks in both models and edge tractions (docs/fracture.md, "The coupled run").

* **Fine part** (x >= x_a, x_a a fine column): the PD nodes, their bonds weighted w_p(x) of
  :class:`~pdfe.solvers.couplings.plate_junction.ZoneWeights` and following the PMB law (the weight multiplies
  the bond's force and energy; s0 is the case's), and left of x_I the zone's fine quads (bilinear, 2 x 2 Gauss)
  weighted 1 - omega. x_a is the leftmost node of any bond of positive weight; the fine column x_a is **tied**:
  not a node set of its own, its nodes follow the coarse column x_a by linear interpolation in y (the fine rows
  lie half a cell inside the plate edges, between two coarse nodes), their bonds and quads act on the coarse
  column through the tie. Tying the column that bonds reach (rather than the one left of it) keeps the quads
  next to it at weight 1 - omega < 1: the junction's critical step at rest rises from below SPEC's 67 ns to
  above it (docs/fracture.md). The zone's bonds (weight < 1) never break (damage there stops the run anyway,
  ``coupling_manager.crack_metrics``).
* **Coarse part** (x in [x0, x_a]): scikit-fem quads of size ``fe.dx`` to the true plate edges; the last column
  is narrower or wider (width in (fe.dx / 2, 3 fe.dx / 2]) so that its right edge is x_a.
* **Cracks**: PD bonds crossing a crack segment are broken at t = 0 (the zone's too); in FE a crack must run
  along a row of the coarse mesh, whose nodes on it (the node at x_a included) are split into an upper and a
  lower copy: elements above use the upper copy (the original index), elements below the lower one (appended),
  so the crack faces are traction-free; fine nodes above or below tie to the matching copy; zone quads that a
  crack crosses are left out.
* **Tractions** (uniform normal traction sigma per edge): in PD sigma dx h per node of the outermost fine row
  or column (x > x_a), in FE the facet load of scikit-fem's ``FacetBasis`` on the coarse edge (exact tributary
  lengths); the shared column carries none (its share, half its coarse edge and the fine column's half cell,
  goes to its neighbours on the edge), so both solvers start from rest with the same column state.

Monolithic form: one state per node (coarse nodes with their copies first, then the free fine nodes x > x_a),
lumped mass, linear K_FE + K_zone and the nonlinear PMB bonds among the PMB's nodes (the tied column, then the
free fine nodes) through the tie T. Partitioned form (:func:`fracture_sides`): FE holds the coarse nodes, PD the
free fine nodes and the coarse column x_a (shared); each step both exchange their partial internal force on the
column, as the elastic graded junction does. :func:`fracture_layout` gives the geometry alone (the handshake's).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.couplings.plate_junction import ZoneWeights, smooth_profile
from pdfe.solvers.plate.pd import PlateBonds, dofs_of, find_bonds, micromodulus, stiffness_matrix
from pdfe.solvers.plate.pmb import BROKEN, NO_FAIL


@dataclass
class FractureJunction:
    """The graded fracture junction (module docstring); global nodes: ``n_coarse`` coarse nodes (split copies
    appended after the structured ones), then the free fine PD nodes x > x_a in the full PD grid's order.

    ``pmb_x`` [n_tied + n_fine, 2] (m): the PMB's nodes, the tied column x_a first; ``tie`` T (sparse, [2 (n_tied +
    n_fine), global dofs]): their displacements from the global ones; ``mass`` (kg per dof), ``K_fe`` / ``K_zone``
    (N/m, global dofs): coarse elements / zone quads through the tie; ``bonds`` among the PMB's nodes (``g`` the
    zone weight), ``states`` (uint8 per bond: pre-cracked broken, no-fail bits); ``column``: the shared coarse
    column x_a (global, by y, a split node's lower copy first); ``split``: (upper, lower) global index pairs of the
    split coarse nodes; loads (N per global dof, times the time profile of ``t_ramp``): ``f_fe`` on FE-only nodes,
    ``f_pd`` on fine nodes, none on the shared column; ``m_fe`` + ``m_pd`` = ``mass`` (the column's on the PD side).
    """

    x: np.ndarray
    n_coarse: int
    pmb_x: np.ndarray
    n_tied: int
    tie: sp.csr_matrix
    mass: np.ndarray
    K_fe: sp.csr_matrix
    K_zone: sp.csr_matrix
    bonds: PlateBonds
    states: np.ndarray
    column: np.ndarray
    split: np.ndarray
    x_a: float
    x_I: float
    weights: ZoneWeights
    f_fe: np.ndarray
    f_pd: np.ndarray
    t_ramp: float
    m_fe: np.ndarray
    m_pd: np.ndarray
    c: float
    volume: float
    dx: float
    n_zone_elements: int
    n_cut_elements: int
    coarse_last_width: float
    n_tied_right: int = 0
    x_b: float | None = None
    x_Ib: float | None = None
    n_coarse_left: int | None = None
    grid_bond: np.ndarray | None = None  #: each bond's index into the whole grid's bonds (``grid_bonds``)

    @property
    def n_tied_left(self) -> int:
        """The tied column x_a's nodes: the PMB's first nodes."""
        return self.n_tied - self.n_tied_right

    @property
    def tied_rows(self) -> np.ndarray:
        """Rows (dofs) of the tie T of the tied nodes: the column x_a's (the PMB's first), then a band's column x_b's
        (the PMB's last)."""
        nl, nr, n = self.n_tied_left, self.n_tied_right, self.pmb_x.shape[0]
        return np.concatenate([np.arange(2 * nl), np.arange(2 * (n - nr), 2 * n)])

    @property
    def n_fine(self) -> int:
        return int(self.x.shape[0] - self.n_coarse)

    @property
    def fine(self) -> np.ndarray:
        """Global indices of the fine PD nodes."""
        return self.n_coarse + np.arange(self.n_fine)

    @property
    def fe_nodes(self) -> np.ndarray:
        return np.arange(self.n_coarse)

    @property
    def pd_nodes(self) -> np.ndarray:
        """The PD solver's nodes in its own order: the fine nodes, then the shared column."""
        return np.concatenate([self.fine, self.column])

    def bond_stiffness(self) -> sp.csr_matrix:
        """The intact bonds' PMB tangent at rest (N/m) on the global dofs (the linear plate's bond stiffness)."""
        intact = self.bonds.subset((self.states & BROKEN) == 0)
        k = stiffness_matrix(intact, self.c, self.volume, self.pmb_x.shape[0])
        return sp.csr_matrix(self.tie.T @ k @ self.tie)

    def linear_stiffness(self) -> sp.csr_matrix:
        """K_FE + K_zone + the bonds' tangent at rest (N/m): the monolithic operator at u = 0."""
        return sp.csr_matrix(self.K_fe + self.K_zone + self.bond_stiffness())

    @functools.cached_property
    def critical_time_step(self) -> float:
        """2 / omega_max (s) of the monolithic operator at rest (every dof free; cached on disk by its bytes)."""
        from pdfe.solvers.integrators.dt_cache import critical_time_step_cached

        return critical_time_step_cached(self.mass, self.linear_stiffness(), np.ones(self.mass.size, dtype=bool))


# ----------------------------------------------------------------------------------------------
# geometry
# ----------------------------------------------------------------------------------------------
def zone_weights(x_I: float, length: float, dx: float, m: float, profile: str = "cosine") -> ZoneWeights:
    """The weights of a zone of ``length`` (m) ending at x_I (m) on a grid of spacing dx (m), horizon m dx:
    omega = 1 at every cut right of x_I (as :func:`~pdfe.solvers.couplings.plate_junction.build_zone_junction`)."""
    P = int(math.floor(m + 0.5))
    S = 0.25 * P * (P - 1)
    x_end = x_I - S * dx
    return ZoneWeights(smooth_profile(x_end - length, length, profile), dx, P)


def band_weights(x_I: float, x_Ib: float, length: float, dx: float, m: float, profile: str = "cosine") -> ZoneWeights:
    """The weights of a PD band between two zones (FE on both sides): :func:`zone_weights`' fade ending at x_I (m)
    on the left, its mirror image starting at x_Ib (m) on the right (omega = 1 on [x_I, x_Ib]). The box averages
    are symmetric, so the right zone's weights are the left one's mirrored as long as the two zones lie apart
    (:func:`fracture_layout` asks for a band at least two horizons wide between them)."""
    P = int(math.floor(m + 0.5))
    S = 0.25 * P * (P - 1)
    left = smooth_profile(x_I - S * dx - length, length, profile)
    right = smooth_profile(-x_Ib - S * dx - length, length, profile)
    return ZoneWeights(lambda x: left(x) * right(-np.asarray(x, dtype=float)), dx, P)


def _bond_weights(zw: ZoneWeights, x: np.ndarray, bonds: PlateBonds, dx: float) -> np.ndarray:
    p = np.rint(bonds.xi[:, 0] / dx).astype(np.int64)
    xmid = 0.5 * (x[bonds.i, 0] + x[bonds.j, 0])
    return zw.bond(np.abs(p), xmid)


@functools.lru_cache(maxsize=8)
def _axes(key: tuple) -> tuple[np.ndarray, np.ndarray]:
    from types import SimpleNamespace

    from pdfe.solvers.plate.fracture_case import plate_grid

    x0, y0, Lx, Ly, dx, grid = key
    geo = SimpleNamespace(x0=x0, y0=y0, Lx=Lx, Ly=Ly)
    xall = plate_grid(SimpleNamespace(geometry=geo, pd=SimpleNamespace(dx=dx, grid=grid)))
    ny = int(round(Ly / dx))
    cols, rows = xall[::ny, 0].copy(), xall[:ny, 1].copy()
    cols.setflags(write=False)
    rows.setflags(write=False)
    return cols, rows


def grid_axes(case) -> tuple[np.ndarray, np.ndarray]:
    """(columns, rows) (m) of the case's PD grid (``plate_grid``: node k is (columns[k // ny], rows[k % ny])),
    computed once per grid in a process (read-only arrays): a moving band asks for its layout often."""
    g, pd = case.geometry, case.pd
    return _axes((g.x0, g.y0, g.Lx, g.Ly, pd.dx, pd.grid))


_GRID_BONDS: dict[tuple, PlateBonds] = {}


def grid_bonds(case) -> PlateBonds:
    """The bonds of the case's whole PD grid (``plate_grid``'s order, sorted by (i, j), beta of ``pd.partial_areas``,
    g = 1), found once per grid in a process (the last two kept): every band's bonds are a range of them."""
    from pdfe.solvers.plate.fracture_case import plate_grid

    g, pd = case.geometry, case.pd
    key = (g.x0, g.y0, g.Lx, g.Ly, pd.dx, pd.horizon_factor, pd.partial_areas, pd.grid)
    if key not in _GRID_BONDS:
        while len(_GRID_BONDS) >= 2:
            _GRID_BONDS.pop(next(iter(_GRID_BONDS)))
        _GRID_BONDS[key] = find_bonds(plate_grid(case), pd.dx, pd.horizon_factor * pd.dx, None, pd.partial_areas)
    return _GRID_BONDS[key]


def band_bonds(case, n0: int, n1: int) -> PlateBonds:
    """The bonds among the grid nodes n0 .. n1 - 1 (a band of whole columns), indices from 0: those of
    :func:`grid_bonds` with both ends in the range, in its order (what ``find_bonds`` on those nodes gives: the same
    pairs, sorted alike, the same xi, length and beta bit for bit)."""
    b, sel = grid_bonds(case), _band_range(case, n0, n1)
    return PlateBonds(b.i[sel] - n0, b.j[sel] - n0, b.xi[sel], b.length[sel], b.beta[sel], b.g[sel])


def _band_range(case, n0: int, n1: int) -> np.ndarray:
    """Indices into :func:`grid_bonds` (increasing) of the bonds among the grid nodes n0 .. n1 - 1."""
    b = grid_bonds(case)
    lo, hi = np.searchsorted(b.i, [n0, n1])
    return lo + np.flatnonzero(b.j[lo:hi] < n1)


def weighted_band_bonds(case, n0: int, n1: int, zw: ZoneWeights, x_I: float, x_Ib: float):
    """(the bonds of positive zone weight among the grid nodes n0 .. n1 - 1, indices from 0, g their weight (as
    :func:`band_bonds` + :func:`_bond_weights`, bit for bit), their indices into :func:`grid_bonds`). The weights are
    evaluated only for the bonds whose box averages can reach a zone: between x_I + R and x_Ib - R (x_Ib = inf: a
    one-sided junction; R = (P^2 / 4 + 2) dx, beyond the averages' reach) every sample of the weight function is 1
    and :meth:`ZoneWeights.bond` gives exactly 1; with the grid ordered by x and the bonds by i, those are the first
    and the last bonds of the range."""
    b, sel = grid_bonds(case), _band_range(case, n0, n1)
    cols, _ = grid_axes(case)
    ny = int(round(case.geometry.Ly / case.pd.dx))  # grid node k lies in column k // ny
    dx = case.pd.dx
    reach = (0.25 * zw.P * zw.P + 2.0) * dx
    bond_x = float(b.length.max()) if b.n else 0.0
    # grid nodes left of x_I + R, right of x_Ib - R - a bond's length: their bonds' positions in sel
    k1 = np.searchsorted(cols, x_I + reach, side="right") * ny
    k2 = np.searchsorted(cols, x_Ib - reach - bond_x) * ny if math.isfinite(x_Ib) else n1
    p1 = int(np.searchsorted(sel, np.searchsorted(b.i, k1)))
    p2 = max(p1, int(np.searchsorted(sel, np.searchsorted(b.i, k2))))
    w = np.ones(sel.size)
    for part in (slice(0, p1), slice(p2, sel.size)):
        s = sel[part]
        xmid = 0.5 * (cols[b.i[s] // ny] + cols[b.j[s] // ny])
        w[part] = zw.bond(np.abs(np.rint(b.xi[s, 0] / dx).astype(np.int64)), xmid)
    keep = w > 0
    sel, w = sel[keep], w[keep]
    return PlateBonds(b.i[sel] - n0, b.j[sel] - n0, b.xi[sel], b.length[sel], b.beta[sel], w), sel


def _crossing(x: np.ndarray, bonds: PlateBonds, segments) -> np.ndarray:
    """``crossing_bonds`` of the bonds (mask), tested only for the bonds whose left end lies left of a segment's
    right end (plus a bond length): with the nodes ordered by x and the bonds by i (a grid's, :func:`band_bonds`)
    those are the first bonds."""
    from pdfe.solvers.plate.cracks import crossing_bonds

    x_end = max(max(a[0], b[0]) for a, b in segments) + (float(bonds.length.max()) if bonds.n else 0.0)
    ordered = bonds.n and np.all(np.diff(x[:, 0]) >= 0) and np.all(np.diff(bonds.i) >= 0)
    stop = int(np.searchsorted(bonds.i, np.searchsorted(x[:, 0], x_end, side="right"))) if ordered else bonds.n
    out = np.zeros(bonds.n, dtype=bool)
    out[:stop] = crossing_bonds(x, bonds.i[:stop], bonds.j[:stop], segments)
    return out


def fracture_zone_start(columns: np.ndarray, zw: ZoneWeights, dx: float, m: float, partial_areas: bool = True) -> int:
    """Index of the fine column x_a among ``columns`` (m, increasing, spacing dx): the leftmost node of a bond of
    positive weight (from the bonds of a strip of rows one horizon high)."""
    rows = 2 * int(math.ceil(m)) + 2
    xs = np.repeat(columns, rows)
    ys = np.tile(np.arange(rows) * dx, columns.size)
    strip = np.column_stack([xs, ys])
    bonds = find_bonds(strip, dx, m * dx, None, partial_areas)
    w = _bond_weights(zw, strip, bonds, dx)
    pos = w > 0
    if not np.any(pos):
        raise ValueError("the zone's bonds all have weight 0: coupling.x_interface lies right of the plate")
    x_min = min(strip[bonds.i[pos], 0].min(), strip[bonds.j[pos], 0].min())
    return int(np.argmin(np.abs(columns - x_min)))


def fracture_band_columns(columns: np.ndarray, zw: ZoneWeights, dx: float, m: float, partial_areas: bool = True):
    """Indices (ia, ib) of the band's tied columns among ``columns`` (m, increasing, spacing dx): the leftmost and
    the rightmost node of a bond of positive weight (from a strip of rows one horizon high)."""
    rows = 2 * int(math.ceil(m)) + 2
    xs = np.repeat(columns, rows)
    ys = np.tile(np.arange(rows) * dx, columns.size)
    strip = np.column_stack([xs, ys])
    bonds = find_bonds(strip, dx, m * dx, None, partial_areas)
    pos = _bond_weights(zw, strip, bonds, dx) > 0
    if not np.any(pos):
        raise ValueError("the band's bonds all have weight 0: coupling.x_interface_right lies left of x_interface")
    ends = np.concatenate([strip[bonds.i[pos], 0], strip[bonds.j[pos], 0]])
    return int(np.argmin(np.abs(columns - ends.min()))), int(np.argmin(np.abs(columns - ends.max())))


def coarse_columns_right(x_b: float, x1: float, dx_fe: float) -> np.ndarray:
    """x of the right coarse mesh's columns (m): x_b, then x1 - k dx_fe (the mirror of :func:`coarse_columns`)."""
    if (x1 - x_b) / dx_fe < 1.5 + 1e-9:
        raise ValueError(f"x_b = {x_b:.6g} m leaves less than 2 FE elements of {dx_fe:.6g} m left of x1 = {x1:.6g} m")
    return -coarse_columns(-x1, -x_b, dx_fe)[::-1]


def coarse_columns(x0: float, x_a: float, dx_fe: float) -> np.ndarray:
    """x of the coarse mesh's columns (m): x0 + k dx_fe, then x_a, the last element's width in (dx_fe/2, 3 dx_fe/2]."""
    r = (x_a - x0) / dx_fe
    k = int(math.ceil(r - 1.5 - 1e-9))
    if k < 1:
        raise ValueError(f"x_a = {x_a:.6g} m leaves less than 2 FE elements of {dx_fe:.6g} m right of x0 = {x0:.6g} m")
    return np.concatenate([x0 + np.arange(k + 1) * dx_fe, [x_a]])


def _crack_rows(case, ys: np.ndarray, x_a: float) -> list[tuple[int, float, float]]:
    """(coarse row, x from, x to) (m) of every crack segment reaching the FE part x <= x_a (each must lie on a row)."""
    g = case.geometry
    tol = 1e-9 * case.fe.dx
    out = []
    for k, c in enumerate(case.cracks or []):
        lo, hi = min(c.x0, c.x1), max(c.x0, c.x1)
        if lo > x_a - tol:
            continue  # all in PD: the broken bonds are the crack
        row = np.flatnonzero(np.abs(ys - c.y0) < tol)
        if c.y0 != c.y1 or row.size != 1:
            raise ValueError(
                f"cracks[{k}] ({c.x0}, {c.y0}) -> ({c.x1}, {c.y1}) reaches the FE part x <= x_a = {x_a:.6g} m of the "
                f"graded fracture junction but does not run along a row of the coarse mesh (y = {g.y0} + j fe.dx, "
                f"fe.dx = {case.fe.dx} m): move coupling.x_interface or the crack, or choose fe.dx to put a row on it"
            )
        out.append((int(row[0]), lo, hi))
    return out


def _split_columns(case, xs: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Which coarse columns xs (m) a crack from x = lo to hi (m) splits: inside it, or at an end on the plate's edge."""
    g = case.geometry
    tol = 1e-9 * case.fe.dx
    inside = (xs > lo + tol) & (xs < hi - tol)
    inside |= (np.abs(xs - lo) < tol) & (abs(lo - g.x0) < tol)
    inside |= (np.abs(xs - hi) < tol) & (abs(hi - (g.x0 + g.Lx)) < tol)
    return inside


def _split_coarse(case, p: np.ndarray, t: np.ndarray, lay: FractureLayout):
    """Split the coarse nodes on the cracks (module docstring): (p, t, (upper, lower) pairs) with the lower copies
    appended to p and used by the elements below."""
    ny1 = lay.ys_c.size
    upper = []
    for row, lo, hi in lay.crack_rows:
        upper += [k * ny1 + row for k in np.flatnonzero(_split_columns(case, lay.xs_c, lo, hi))]
    upper = np.unique(np.asarray(upper, dtype=np.int64))
    lower = p.shape[1] + np.arange(upper.size)
    if upper.size:
        copy_of = -np.ones(p.shape[1], dtype=np.int64)
        copy_of[upper] = lower
        yc = p[1, t].mean(axis=0)
        below = yc[None, :] < p[1, t]  # element corners above the element's centre: its top nodes
        use = below & (copy_of[t] >= 0)
        t = t.copy()
        t[use] = copy_of[t[use]]
        p = np.hstack([p, p[:, upper]])
    return p, t, np.column_stack([upper, lower])


def _cut_elements(mesh, segments) -> np.ndarray:
    """Boolean mask of the quads of ``mesh`` that a segment crosses (one of its edges or diagonals)."""
    from pdfe.solvers.plate.cracks import crossing_bonds

    x = mesh.p.T
    cut = np.zeros(mesh.t.shape[1], dtype=bool)
    if not segments:
        return cut
    t = mesh.t
    for a, b in ((0, 1), (1, 2), (2, 3), (3, 0), (0, 2), (1, 3)):
        cut |= crossing_bonds(x, t[a], t[b], segments)
    return cut


def _column_tie(ys_c: np.ndarray, column: np.ndarray, lower_of: dict[int, int], y: np.ndarray):
    """For fine points at heights y (m) on the column x_a: the two coarse nodes (global) and the upper weight;
    a fine point just below a split node ties to its lower copy."""
    dy = np.diff(ys_c)
    k = np.clip(np.searchsorted(ys_c, y, side="right") - 1, 0, ys_c.size - 2)
    w = (y - ys_c[k]) / dy[k]
    if np.any(w <= 0) or np.any(w >= 1):
        raise RuntimeError("a fine node of the column x_a lies on a coarse row: the tie needs it strictly between two")
    lo, hi = column[k], column[k + 1]
    hi = np.array([lower_of.get(int(n), int(n)) for n in hi], dtype=np.int64)
    return lo, hi, w


# ----------------------------------------------------------------------------------------------
# the junction
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FractureLayout:
    """Where the junction's parts lie (m): the zone [x_a, x_I] and its ``weights``, the PD grid's ``columns`` and
    ``rows``, x_a = ``columns[ia]``, the coarse mesh's columns ``xs_c`` and rows ``ys_c``, and ``crack_rows``: (row,
    x from, x to) of the cracks along coarse rows (:func:`fracture_layout`)."""

    x_a: float
    x_I: float
    weights: ZoneWeights
    columns: np.ndarray
    rows: np.ndarray
    ia: int
    xs_c: np.ndarray
    ys_c: np.ndarray
    crack_rows: list
    x_b: float | None = None
    x_Ib: float | None = None
    ib: int | None = None
    xs_r: np.ndarray | None = None

    @property
    def band(self) -> bool:
        """FE on both sides of the PD region (``coupling.x_interface_right`` given)."""
        return self.x_b is not None

    def column_x(self, case) -> np.ndarray:
        """The shared columns' nodes [n, 2] (m): the coarse nodes at x_a by y, a split node twice (lower copy
        first), then (a band) the coarse nodes at x_b by y."""
        ys = []
        for k, y in enumerate(self.ys_c):
            n = 1 + sum(
                int(r == k and _split_columns(case, np.array([self.x_a]), lo, hi)[0]) for r, lo, hi in self.crack_rows
            )
            ys += [y] * n
        out = np.column_stack([np.full(len(ys), self.x_a), ys])
        if self.band:
            out = np.vstack([out, np.column_stack([np.full(self.ys_c.size, self.x_b), self.ys_c])])
        return out


def fracture_layout(case, x_right: float | None = None) -> FractureLayout:
    """The :class:`FractureLayout` of a fracture plate case (no matrices: what the manager checks at the handshake);
    ValueError naming the fields when the junction does not fit the plate. ``x_right`` (m; default
    ``coupling.x_interface_right``): the right interface x_Ib of a PD band with FE on both sides (None: PD to the
    plate's right edge)."""

    g, pd, cp = case.geometry, case.pd, case.coupling
    if x_right is None:
        x_right = getattr(cp, "x_interface_right", None)
    if x_right is not None:
        return _band_layout(case, float(x_right))
    if pd.grid != "cells":
        raise ValueError("the graded fracture junction takes the cell-centred PD grid (pd.grid = 'cells')")
    if g.fixed_x0:
        raise ValueError("the graded fracture junction takes free edges (geometry.fixed_edge = 'none')")
    dx, dxf = pd.dx, case.fe.dx
    cols, rows = grid_axes(case)
    zw = zone_weights(cp.x_interface, cp.zone_length, dx, pd.horizon_factor, cp.zone_profile)
    ia = fracture_zone_start(cols, zw, dx, pd.horizon_factor, pd.partial_areas)
    x_a = float(cols[ia])
    if x_a - g.x0 < 2 * dxf:
        raise ValueError(
            f"coupling.x_interface = {cp.x_interface} m with coupling.zone_length = {cp.zone_length} m: the zone "
            f"starts at x_a = {x_a:.6g} m, less than 2 FE elements (fe.dx = {dxf} m) right of the edge x = {g.x0} m"
        )
    xs_c = coarse_columns(g.x0, x_a, dxf)
    nyc = int(round(g.Ly / dxf))
    ys_c = g.y0 + np.arange(nyc + 1) * (g.Ly / nyc)
    for c in case.cracks or []:  # rows on a crack line hold its y exactly
        ys_c[np.abs(ys_c - c.y0) < 1e-9 * dxf] = c.y0
    return FractureLayout(x_a, float(cp.x_interface), zw, cols, rows, ia, xs_c, ys_c, _crack_rows(case, ys_c, x_a))


@functools.lru_cache(maxsize=64)
def _band_ends(key: tuple, partial_areas: bool) -> tuple[int, int]:
    """:func:`fracture_band_columns` of (columns, x_I, x_Ib, zone length, dx, m, profile), cached: a moving band's
    layout is asked for by both sides and every check of a move."""
    cols, x_I, x_Ib, length, dx, m, profile = key
    zw = band_weights(x_I, x_Ib, length, dx, m, profile)
    cols = np.asarray(cols)
    # the columns near the two fades only: the bonds that give the ends lie there, their weights are those of the
    # whole row of columns (a bond's weight depends on its midpoint and x-extent)
    P = int(math.floor(m + 0.5))
    reach = (2.0 * m + 0.25 * P * P + 4.0) * dx
    fade = 0.25 * P * (P - 1) * dx + length + reach
    near = (np.abs(cols - x_I) <= fade) | (np.abs(cols - x_Ib) <= fade)
    sub = np.flatnonzero(near)
    ia, ib = fracture_band_columns(cols[sub], zw, dx, m, partial_areas)
    return int(sub[ia]), int(sub[ib])


def _band_layout(case, x_Ib: float) -> FractureLayout:
    """The layout of a PD band [x_a, x_b] (FE on both sides) with interfaces x_I = coupling.x_interface, x_Ib."""

    g, pd, cp = case.geometry, case.pd, case.coupling
    if pd.grid != "cells":
        raise ValueError("the graded fracture junction takes the cell-centred PD grid (pd.grid = 'cells')")
    if g.fixed_x0:
        raise ValueError("the graded fracture junction takes free edges (geometry.fixed_edge = 'none')")
    dx, dxf, delta = pd.dx, case.fe.dx, case.delta
    x1 = g.x0 + g.Lx
    if x_Ib - cp.x_interface < 2 * delta + 2 * cp.zone_length:
        raise ValueError(
            f"coupling.x_interface_right = {x_Ib} m lies less than 2 horizons (+ both zones) right of "
            f"coupling.x_interface = {cp.x_interface} m: the band's two zones would overlap; valid: > "
            f"{cp.x_interface + 2 * delta + 2 * cp.zone_length:.6g} m"
        )
    cols, rows = grid_axes(case)
    zw = band_weights(cp.x_interface, x_Ib, cp.zone_length, dx, pd.horizon_factor, cp.zone_profile)
    key = (tuple(cols.tolist()), cp.x_interface, x_Ib, cp.zone_length, dx, pd.horizon_factor, cp.zone_profile)
    ia, ib = _band_ends(key, pd.partial_areas)
    x_a, x_b = float(cols[ia]), float(cols[ib])
    if x_a - g.x0 < 2 * dxf or x1 - x_b < 2 * dxf:
        raise ValueError(
            f"coupling.x_interface = {cp.x_interface} m, x_interface_right = {x_Ib} m: the band "
            f"[{x_a:.6g}, {x_b:.6g}] m leaves less than 2 FE elements (fe.dx = {dxf} m)"
            f" to an edge of the plate [{g.x0}, {x1}] m"
        )
    xs_c = coarse_columns(g.x0, x_a, dxf)
    xs_r = coarse_columns_right(x_b, x1, dxf)
    nyc = int(round(g.Ly / dxf))
    ys_c = g.y0 + np.arange(nyc + 1) * (g.Ly / nyc)
    for c in case.cracks or []:
        ys_c[np.abs(ys_c - c.y0) < 1e-9 * dxf] = c.y0
    for k, c in enumerate(case.cracks or []):
        if max(c.x0, c.x1) > x_b - 1e-9 * dxf:
            raise ValueError(
                f"cracks[{k}] reaches the right FE part x >= x_b = {x_b:.6g} m of the PD band "
                f"(coupling.x_interface_right = {x_Ib} m): cracks in FE run from the left edge only; move "
                "coupling.x_interface_right right of the crack"
            )
    crack_rows = _crack_rows(case, ys_c, x_a)
    return FractureLayout(x_a, float(cp.x_interface), zw, cols, rows, ia, xs_c, ys_c, crack_rows, x_b, x_Ib, ib, xs_r)


def build_fracture_junction(case, D_fe: np.ndarray | None = None, x_right: float | None = None) -> FractureJunction:
    """The graded fracture junction of a fracture plate case (``material.G0``; module docstring): coupling.x_interface
    (x_I), coupling.zone_length and zone_profile, fe.dx, the PD grid (``pd.grid = "cells"``), cracks, tractions.
    ``D_fe``: the FE tensor (Pa, Voigt) of the coarse and the zone's quads (default plane stress with material.nu;
    ``plate_junction.lattice_D`` makes the patch test exact). ``x_right`` (m; default
    ``coupling.x_interface_right``): a PD band [x_a, x_b] with a mirrored junction and FE right of x_b too."""
    import skfem as fem

    from pdfe.solvers.plate.fe import assemble, plane_stress_D
    from pdfe.solvers.plate.fracture_case import crack_segments, no_fail_nodes, plate_grid

    g, mat, pd = case.geometry, case.material, case.pd
    lay = fracture_layout(case, x_right)
    dx, m, h = pd.dx, pd.horizon_factor, g.h
    tol = 1e-9 * dx
    D = plane_stress_D(mat.E, mat.nu) if D_fe is None else np.asarray(D_fe, dtype=float)
    xall = plate_grid(case)
    ny = lay.rows.size
    cols, rows_y, zw, ia, x_a, x_I = lay.columns, lay.rows, lay.weights, lay.ia, lay.x_a, lay.x_I
    xs_c, ys_c = lay.xs_c, lay.ys_c
    nyc = ys_c.size - 1
    mesh0 = fem.MeshQuad.init_tensor(xs_c, ys_c)
    p, t, split = _split_coarse(case, mesh0.p, mesh0.t, lay)
    n_left = p.shape[1]
    if lay.band:  # the right coarse mesh, appended (its first column is x_b): both from pieces assembled once
        Kc, mc, loads, p_r = _band_coarse(case, lay, p, t, D)
        p = np.hstack([p, p_r])
    else:
        Kc, mc, loads = _mesh_pieces(case, p, t, D)
    nc = p.shape[1]
    lower_of = {int(u): int(lo) for u, lo in split}
    col_struct = (xs_c.size - 1) * (nyc + 1) + np.arange(nyc + 1)  # the structured coarse column x_a, by y
    column = np.concatenate([[lower_of[n], n] if n in lower_of else [n] for n in col_struct]).astype(np.int64)
    col_right = n_left + np.arange(nyc + 1) if lay.band else None  # the coarse column x_b, by y
    if lay.band:
        column = np.concatenate([column, col_right])
    # -- PD nodes in [x_a, x_b] (the full grid's order; the column x_a first, tied, the column x_b last, tied) ----
    inside = xall[:, 0] > x_a - tol
    if lay.band:
        inside &= xall[:, 0] < lay.x_b + tol
    xp = xall[inside]
    n_right = ny if lay.band else 0
    nf = xp.shape[0] - ny - n_right
    ng = nc + nf
    lo, hi, wy = _column_tie(ys_c, col_struct, lower_of, xp[:ny, 1])
    k = np.arange(ny, ny + nf)
    r_, c_, v_ = [], [], []
    tied_r = ny + nf + np.arange(n_right)
    for a in range(2):
        r_ += [2 * k + a, 2 * np.arange(ny) + a, 2 * np.arange(ny) + a]
        c_ += [2 * (nc + k - ny) + a, 2 * lo + a, 2 * hi + a]
        v_ += [np.ones(k.size), 1.0 - wy, wy]
    if lay.band:
        lo_r, hi_r, wy_r = _column_tie(ys_c, col_right, {}, xp[tied_r, 1])
        for a in range(2):
            r_ += [2 * tied_r + a, 2 * tied_r + a]
            c_ += [2 * lo_r + a, 2 * hi_r + a]
            v_ += [1.0 - wy_r, wy_r]
    T = sp.csr_matrix((np.concatenate(v_), (np.concatenate(r_), np.concatenate(c_))), shape=(2 * xp.shape[0], 2 * ng))
    om = zw.omega(cols[:-1] + 0.5 * dx)
    segments = crack_segments(case)
    Gc = sp.csr_matrix((np.ones(2 * nc), (np.arange(2 * nc), np.arange(2 * nc))), shape=(2 * nc, 2 * ng))
    if lay.band:  # the coarse dofs are the first: K_fe is Kc with empty rows and columns appended
        K_fe = sp.csr_matrix(
            (Kc.data.copy(), Kc.indices.copy(), np.concatenate([Kc.indptr, np.full(2 * (ng - nc), Kc.indptr[-1])])),
            shape=(2 * ng, 2 * ng),
        )
        K_fe.eliminate_zeros()  # as the product of the one-sided junction
    else:
        K_fe = sp.csr_matrix(Gc.T @ Kc @ Gc)
    if lay.band:  # the quads of both zones (weight 1 - omega > 0), a mesh each: PMB columns c0 .. c1 of the band
        active = np.flatnonzero(om[ia : lay.ib] < 1.0)
        mid = 0.5 * (lay.ib - ia)
        spans = [(0, int(active[active < mid].max()) + 1), (int(active[active >= mid].min()), lay.ib - ia)]
    else:
        last = int(np.max(np.flatnonzero(om < 1.0), initial=ia)) + 1  # the last column a zone quad reaches
        spans = [(0, last - ia)]
    K_zone = sp.csr_matrix((2 * ng, 2 * ng))
    n_zone = n_cut = 0
    for c0, c1 in spans:
        qmesh = fem.MeshQuad.init_tensor(cols[ia + c0 : ia + c1 + 1], rows_y)  # its node q is PMB node c0 ny + q
        cut = _cut_elements(qmesh, segments)
        w_zone = 1.0 - zw.omega(qmesh.p[0, qmesh.t].mean(axis=0))
        w_el = w_zone * ~cut
        Kq, _, _ = assemble(qmesh, mat.E, mat.rho, h, mat.nu, D, column_weight=lambda xc, w=w_el: w)
        G = sp.csr_matrix(T[2 * c0 * ny : 2 * (c0 * ny + qmesh.p.shape[1])])
        K_zone = K_zone + sp.csr_matrix(G.T @ Kq @ G) if lay.band else sp.csr_matrix(G.T @ Kq @ G)
        n_zone += int(np.count_nonzero(w_el > 0))
        n_cut += int(np.count_nonzero(cut & (w_zone > 0)))
    K_zone = sp.csr_matrix(K_zone)
    K_zone.eliminate_zeros()
    # -- lumped mass: coarse row sums, rho V per free fine node, the half cells of the tied columns --------------
    V = h * dx * dx
    m_p = np.full(2 * xp.shape[0], mat.rho * V)
    m_p[: 2 * ny] *= 0.5
    if lay.band:
        m_p[2 * (ny + nf) :] *= 0.5
    mass = Gc.T @ mc + T.T @ m_p
    # -- bonds of the PD nodes, weighted, pre-cracked, no-fail -------------------------------------------------
    delta = m * dx
    # a range of the whole grid's bonds (the PD nodes are whole columns of it), weighted near the zones only
    n0 = lay.ia * ny
    if not np.array_equal(xp, xall[n0 : n0 + xp.shape[0]]):
        raise RuntimeError("the junction's PD nodes are not a range of the plate's grid")
    bonds, grid_bond = weighted_band_bonds(case, n0, n0 + xp.shape[0], zw, x_I, lay.x_Ib if lay.band else math.inf)
    if np.any(bonds.g[bonds.i < ny] >= 1.0) or np.any(bonds.g[bonds.j >= ny + nf] >= 1.0):
        raise RuntimeError("a bond of a tied column has weight 1: the zone must end inside the PD region")
    states = np.zeros(bonds.n, dtype=np.uint8)
    if segments:
        states[_crossing(xp, bonds, segments)] |= BROKEN
    nofail = np.zeros(xp.shape[0], dtype=bool)
    nofail[no_fail_nodes(case, xp)] = True
    states[nofail[bonds.i] | nofail[bonds.j] | (bonds.g < 1.0)] |= NO_FAIL
    # -- tractions ---------------------------------------------------------------------------------------------
    f_fe, f_pd, ramp = _tractions(case, loads, nc, xp[ny : ny + nf], col_struct, ng, col_right)
    shared = np.zeros(ng, dtype=bool)
    shared[column] = True
    m_fe = np.zeros(2 * ng)
    fe_only = dofs_of(np.flatnonzero(~shared[:nc]))
    m_fe[fe_only] = mass[fe_only]
    return FractureJunction(
        x=np.vstack([p.T, xp[ny : ny + nf]]),
        pmb_x=xp,
        n_tied=ny + n_right,
        tie=T,
        n_coarse=nc,
        mass=mass,
        K_fe=K_fe,
        K_zone=K_zone,
        bonds=bonds,
        states=states,
        column=column,
        split=split,
        x_a=x_a,
        x_I=float(x_I),
        weights=zw,
        f_fe=f_fe,
        f_pd=f_pd,
        t_ramp=ramp,
        m_fe=m_fe,
        m_pd=mass - m_fe,
        c=micromodulus(mat.E, h, delta),
        volume=V,
        dx=dx,
        n_zone_elements=n_zone,
        n_cut_elements=n_cut,
        coarse_last_width=float(xs_c[-1] - xs_c[-2]),
        n_tied_right=n_right,
        x_b=lay.x_b,
        x_Ib=lay.x_Ib,
        n_coarse_left=n_left,
        grid_bond=grid_bond,
    )


def _facet_loads(case, mesh, basis) -> list:
    """Per edge traction of the case (its order) the load (N, [n nodes, 2]) of scikit-fem's ``FacetBasis`` on the
    facets of ``mesh`` on that edge; None where the mesh has none there."""
    import skfem as fem

    from pdfe.cases.plate import EDGES

    g = case.geometry
    bounds = {"left": g.x0, "right": g.x0 + g.Lx, "bottom": g.y0, "top": g.y0 + g.Ly}
    tol = 1e-9 * g.Lx
    out = []
    for tr in case.loading.tractions or []:
        axis, _ = EDGES[tr.edge]
        at = bounds[tr.edge]
        facets = mesh.facets_satisfying(lambda x, a=axis, v=at: np.abs(x[a] - v) < tol)
        if not facets.size:
            out.append(None)
            continue
        fb = fem.FacetBasis(mesh, basis.elem, facets=facets, intorder=3)

        @fem.LinearForm
        def load(v, w, s=tr.sigma):
            return s * g.h * (v[0] * w.n[0] + v[1] * w.n[1])

        out.append(fem.asm(load, fb).reshape(-1, 2))
    return out


_PIECES: dict[tuple, tuple] = {}


def _mesh_pieces(case, p: np.ndarray, t: np.ndarray, D: np.ndarray, cache: bool = True):
    """(K (N/m, csr, sorted indices), lumped mass (kg per dof: consistent mass row sums), facet loads
    (:func:`_facet_loads`)) of the quad mesh (p [2, n] m, t [4, m]); ``cache``: kept per mesh, material and loads
    in this process (the last four): a band's left coarse mesh and the regular right one do not change in a move."""
    import skfem as fem

    from pdfe.solvers.plate.fe import assemble

    mat, g = case.material, case.geometry
    key = (p.tobytes(), t.tobytes(), D.tobytes(), mat.E, mat.rho, mat.nu, g.h, g.x0, g.y0, g.Lx, g.Ly)
    key += tuple((tr.edge, tr.sigma) for tr in case.loading.tractions or [])
    if cache and key in _PIECES:
        return _PIECES[key]
    mesh = fem.MeshQuad(np.ascontiguousarray(p), np.ascontiguousarray(t))
    K, M, basis = assemble(mesh, mat.E, mat.rho, g.h, mat.nu, D)
    K.sort_indices()
    out = (K, np.asarray(M.sum(axis=1)).ravel(), _facet_loads(case, mesh, basis))
    if cache:
        while len(_PIECES) >= 4:
            _PIECES.pop(next(iter(_PIECES)))
        _PIECES[key] = out
    return out


def _band_coarse(case, lay: FractureLayout, p_left: np.ndarray, t_left: np.ndarray, D: np.ndarray):
    """(K (N/m, csr on both coarse meshes' dofs), lumped mass (kg per dof), facet loads, the right mesh's nodes
    [2, n] (m)) of a band's coarse meshes, the left one's nodes first. The left mesh and the **regular right mesh**
    (the columns x1 - k fe.dx of the whole plate) are assembled once in a process (:func:`_mesh_pieces`); a band's
    right mesh [x_b, x1 - k fe.dx, ..., x1] takes its first two columns' rows (stiffness, mass, loads) from a
    mesh of its first two elements' columns, assembled here (every element of those nodes is in it), and every
    other row from the regular mesh's (the same elements): a move assembles two columns of elements, not the mesh."""
    g, dxf = case.geometry, case.fe.dx
    x1 = g.x0 + g.Lx
    xs_r, ys = lay.xs_r, lay.ys_c
    ny1 = ys.size
    kmax = int(math.ceil(g.Lx / dxf))
    reg = -(-x1 + np.arange(kmax + 1) * dxf)[::-1]  # coarse_columns_right's regular columns, bit for bit
    k = xs_r.size - 2
    if k < 1 or not np.array_equal(xs_r[1:], reg[kmax - k :]):
        raise RuntimeError("the right coarse mesh's columns are not the regular columns x1 - k fe.dx")
    kl, ml, ll = _mesh_pieces(case, p_left, t_left, D)
    mreg = fem_tensor(reg, ys)
    kr, mr, lr = _mesh_pieces(case, mreg.p, mreg.t, D)
    mh = fem_tensor(xs_r[:3], ys)
    kh, mhd, lh = _mesh_pieces(case, mh.p, mh.t, D, cache=False)
    nh = 2 * ny1  # the head's rows: the nodes of the columns x_b and x1 - k fe.dx
    j0 = kmax - k + 1  # the regular mesh's column of the right mesh's third one
    r0, shift = 2 * j0 * ny1, 2 * (j0 - 2) * ny1
    n_right = ny1 * xs_r.size
    a0 = kh.indptr[2 * nh]
    indptr_r = np.concatenate([kh.indptr[: 2 * nh + 1], a0 + kr.indptr[r0 + 1 :] - kr.indptr[r0]])
    indices_r = np.concatenate([kh.indices[:a0], kr.indices[kr.indptr[r0] :] - shift])
    data_r = np.concatenate([kh.data[:a0], kr.data[kr.indptr[r0] :]])
    nl2 = kl.shape[0]
    n2 = nl2 + 2 * n_right
    K = sp.csr_matrix(
        (
            np.concatenate([kl.data, data_r]),
            np.concatenate([kl.indices, indices_r + nl2]),
            np.concatenate([kl.indptr, kl.indptr[-1] + indptr_r[1:]]),
        ),
        shape=(n2, n2),
    )
    mass = np.concatenate([ml, mhd[: 2 * nh], mr[r0:]])
    loads = []
    for a, b, c in zip(ll, lh, lr, strict=True):
        if a is None and b is None and c is None:
            loads.append(None)
            continue
        nl = p_left.shape[1]
        a = np.zeros((nl, 2)) if a is None else a
        b = np.zeros((3 * ny1, 2)) if b is None else b
        c = np.zeros((reg.size * ny1, 2)) if c is None else c
        loads.append(np.vstack([a, b[:nh], c[j0 * ny1 :]]))
    return K, mass, loads, tensor_nodes(xs_r, ys)


def fem_tensor(xs: np.ndarray, ys: np.ndarray):
    """scikit-fem's tensor quad mesh of the columns ``xs`` and rows ``ys`` (m)."""
    import skfem as fem

    return fem.MeshQuad.init_tensor(xs, ys)


def tensor_nodes(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The nodes [2, n] (m) of ``fem_tensor(xs, ys)`` (its order: column by column) without building the mesh."""
    X, Y = np.meshgrid(np.sort(xs), np.sort(ys))
    return np.vstack((X.flatten("F"), Y.flatten("F")))


def _tractions(case, loads: list, nc: int, xf: np.ndarray, col_struct: np.ndarray, ng: int, col_right=None):
    """(f_fe, f_pd, ramp): the case's edge tractions as forces (N per global dof; module docstring), none on the
    shared column: its coarse edge's half goes to the FE node before it, the fine column's half cell to the first
    free fine node (both sides start from rest with the column's force exchanged: a load there at t = 0 would give
    its two copies different first accelerations); a band's column x_b likewise (to the FE node after it, the half
    cell [x_b - dx/2, x_b] to the last free fine node)."""
    from pdfe.cases.plate import EDGES

    g, dx, h = case.geometry, case.pd.dx, case.geometry.h
    f_fe, f_pd = np.zeros(2 * ng), np.zeros(2 * ng)
    trs = case.loading.tractions or []
    ramps = {tr.ramp for tr in trs}
    if len(ramps) > 1:
        raise ValueError(f"edge tractions with different time profiles (ramp {sorted(ramps)} s) are not supported")
    bounds = {"left": g.x0, "right": g.x0 + g.Lx, "bottom": g.y0, "top": g.y0 + g.Ly}
    before = col_struct - col_struct.size  # the structured coarse column left of x_a
    for tr, fc in zip(trs, loads, strict=True):
        axis, side = EDGES[tr.edge]
        at = bounds[tr.edge]
        if fc is not None:
            fc = fc.copy()
            fc[before] += fc[col_struct]
            fc[col_struct] = 0.0
            if col_right is not None:
                after = col_right + col_right.size  # the right mesh's second column
                fc[after] += fc[col_right]
                fc[col_right] = 0.0
            f_fe[: 2 * nc] += fc.ravel()
        c = xf[:, axis]
        row = np.flatnonzero(np.abs(c - (at - side * 0.5 * dx)) < 0.25 * dx)
        f_pd[2 * (nc + row) + axis] += side * tr.sigma * dx * h
        if axis == 1 and row.size:  # the fine column x_a's half cell [x_a, x_a + dx/2] of this edge
            first = row[np.argmin(xf[row, 0])]
            f_pd[2 * (nc + first) + axis] += side * tr.sigma * 0.5 * dx * h
            if col_right is not None:
                last = row[np.argmax(xf[row, 0])]
                f_pd[2 * (nc + last) + axis] += side * tr.sigma * 0.5 * dx * h
    return f_fe, f_pd, (ramps.pop() if ramps else 0.0)


# ----------------------------------------------------------------------------------------------
# the partitioned form
# ----------------------------------------------------------------------------------------------
@dataclass
class FractureSide:
    """What one solver of the partitioned fracture junction is built from, in its own node order.

    ``nodes``: its global nodes; ``stiffness`` (N/m): its linear part on them (FE: the coarse elements; PD: the
    zone quads); ``mass`` (kg per dof): the full mass on every dof (shared: both sides'); ``kinetic_mass``: its
    own part (the shared column's on the PD side); ``shared``: local indices of the column nodes, in the order
    both exchange; ``load`` (N per dof): its tractions (none on the column).
    """

    nodes: np.ndarray
    stiffness: sp.csr_matrix
    mass: np.ndarray
    kinetic_mass: np.ndarray
    shared: np.ndarray
    load: np.ndarray


def fracture_sides(j: FractureJunction) -> tuple[FractureSide, FractureSide]:
    """The FE and the PD side of the partitioned junction (:class:`FractureSide`): FE the coarse nodes, PD the fine
    nodes then the column x_a."""
    return fracture_side_of(j, "fe"), fracture_side_of(j, "pd")


def fracture_side_of(j: FractureJunction, side: str) -> FractureSide:
    """The ``side`` ("fe" or "pd") of :func:`fracture_sides` alone."""
    parts = {"fe": (j.fe_nodes, j.K_fe, j.m_fe, j.f_fe), "pd": (j.pd_nodes, j.K_zone, j.m_pd, j.f_pd)}
    nodes, K, m_own, f = parts[side]
    d = dofs_of(nodes)
    loc = -np.ones(j.x.shape[0], dtype=np.int64)
    loc[nodes] = np.arange(nodes.size)
    return FractureSide(
        nodes=nodes,
        stiffness=sp.csr_matrix(K[d][:, d]),
        mass=j.mass[d].copy(),
        kinetic_mass=m_own[d].copy(),
        shared=loc[j.column],
        load=f[d].copy(),
    )
