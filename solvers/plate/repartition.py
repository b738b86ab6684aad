"""Moving the right interface of a PD band (the adaptive PD zone, docs/adaptive.md): FE hands elements to PD.

A fracture case with ``coupling.x_interface_right`` couples FE left of x_a and right of x_b with a PD band
[x_a, x_b] (``solvers.couplings.fracture_junction``). A repartition moves x_b right (the band only grows), in
three phases that leave both solvers unchanged until every check has passed:

1. :func:`offer` (FE, read-only): the FE elements of its right mesh that the new band covers (their ids, corner
   nodes, and u, v, a there: a :class:`Transfer`); refused (:class:`RepartitionError`) when the new interface
   does not lie right of the current one or the band would not fit the plate.
2. :func:`accept` (PD): the transfer checked (element ids once each, elements that do not overlap, nodes inside
   the plate, state arrays of the nodes' shape, finite, the elements the new layout removes and no other), then
   a new PD solver on the new band: its nodes that the old one had keep their state, the others (the old tied
   column x_b and every point up to the new x_b) take FE's field by FE's bilinear shape functions on the
   transferred elements; bonds that were broken stay broken (by their two end points), the fracture counters
   carry over.
3. :func:`commit` (FE): the new FE solver (the elements gone, the new first column x_b from its shape functions).

Then :func:`settle` gives both the acceleration of the new partition at the committed state: each side's own
force, the shared columns' partial forces exchanged (velocity Verlet's a_n = M^-1 f(u_n) of the new operator).
Nothing breaks during the move (the new bonds are evaluated without breaking until the next step). Units: m, s,
m/s, m/s^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pdfe.solvers.matching import match_occurrences

REPARTITION = "repartition"  #: the capability (and protocol operation) of a solver that can move its interface


class RepartitionError(ValueError):
    """A repartition request or transfer refused: the message names the field, the value and what is valid."""


@dataclass
class Transfer:
    """What FE hands to PD: the new right interface ``x_right`` (m, the band's x_Ib), the committed ``step`` both are
    at, the FE ``elements`` (ids in FE's mesh) that go, their corners ``conn`` [m, 4] (indices into ``nodes``),
    ``nodes`` [n, 2] (m) and FE's ``u``, ``v``, ``a`` [n, 2] there (m, m/s, m/s^2)."""

    x_right: float
    step: int
    elements: np.ndarray
    conn: np.ndarray
    nodes: np.ndarray
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("elements", "conn", "nodes", "u", "v", "a")}


def band_case(case, x_right: float):
    """The case with ``coupling.x_interface_right = x_right`` (m): the band after a move (its own digest); x_right =
    inf: PD to the plate's right edge (no right FE, ``x_interface_right`` unset)."""
    x = None if math.isinf(x_right) else float(x_right)
    cp = case.coupling.model_copy(update={"x_interface_right": x})
    return case.model_copy(update={"coupling": cp})


def _layout(case, x_right: float, what: str):
    from pdfe.solvers.couplings.fracture_junction import fracture_layout

    try:
        if math.isinf(x_right):
            return fracture_layout(band_case(case, x_right))
        return fracture_layout(case, x_right)
    except ValueError as err:
        raise RepartitionError(f"{what}: x_right = {x_right} m: {err}") from None


def right_mesh(case):
    """(element ids, element corners [m, 4] as FE node indices, the mesh's x columns) of the FE solver's right mesh
    (x >= x_b) of a band case: the coarse mesh's elements after the left mesh's (its nodes after the left's)."""
    import skfem as fem

    from pdfe.solvers.plate.factory import fracture_junction

    j = fracture_junction(case)
    lay = _layout(case, case.coupling.x_interface_right, "coupling.x_interface_right")
    m = fem.MeshQuad.init_tensor(lay.xs_r, lay.ys_c)
    n_left_el = (lay.xs_c.size - 1) * (lay.ys_c.size - 1)
    return n_left_el + np.arange(m.t.shape[1]), m.t.T + j.n_coarse_left, lay.xs_r


def _check_move(case, x_right: float):
    """The current and the new layout of a move to ``x_right`` (m), refused unless the band grows and fits."""
    cur = case.coupling.x_interface_right
    if cur is None:
        raise RepartitionError(
            "repartition: the case has no PD band (coupling.x_interface_right is not set): its interface is fixed"
        )
    if not isinstance(x_right, float | int) or math.isnan(x_right) or x_right <= cur:
        raise RepartitionError(
            f"repartition: x_right = {x_right!r} m; the PD band only grows: valid is x > the current "
            f"coupling.x_interface_right = {cur} m (inf: PD to the right edge)"
        )
    old = _layout(case, cur, "coupling.x_interface_right")
    new = _layout(case, float(x_right), "repartition")
    if new.band and new.x_b <= old.x_b:
        raise RepartitionError(
            f"repartition: x_right = {x_right} m moves no PD column (x_b stays {old.x_b:.6g} m); valid: x_right >= "
            f"{cur + case.pd.dx} m"
        )
    return old, new


def _going(case, x_right: float) -> np.ndarray:
    """Mask over FE's right-mesh elements that a move to ``x_right`` removes: every element left of the new
    mesh's second column (the new first element [x_b, ...] replaces them)."""
    _, new = _check_move(case, x_right)
    ids, conn, xs = right_mesh(case)
    from pdfe.solvers.plate.factory import fracture_junction

    x = fracture_junction(case).x
    if not new.band:  # PD to the right edge: every element of the right mesh goes
        return np.ones(conn.shape[0], dtype=bool)
    left = x[conn, 0].min(axis=1)
    return left < new.xs_r[1] - 1e-9 * case.fe.dx


def offer(fe, case, x_right: float) -> Transfer:
    """Phase 1 (FE, changes nothing): the :class:`Transfer` of a move of the band's right interface to ``x_right``
    (m): the elements that go, their nodes and FE's committed u, v, a there."""
    if getattr(fe, "trial_pending", False):
        raise RepartitionError(f"repartition: {fe.name} has a trial step pending: commit() or rollback() first")
    go = _going(case, x_right)
    ids, conn, _ = right_mesh(case)
    ids, conn = ids[go], conn[go]
    nodes, local = np.unique(conn.ravel(), return_inverse=True)
    f = fe.fields()
    return Transfer(
        x_right=float(x_right),
        step=int(fe.committed_step()),
        elements=ids,
        conn=local.reshape(conn.shape),
        nodes=f["x"][nodes],
        u=f["u"][nodes],
        v=f["v"][nodes],
        a=f["a"][nodes],
    )


def check_transfer(case, tr: Transfer, step: int) -> None:
    """Refuse a malformed or inconsistent :class:`Transfer` (:class:`RepartitionError` naming what and why): the
    arrays' shapes and values, element ids once each and the ones the move removes, elements inside the plate
    that do not overlap, the committed step both are at."""
    g = case.geometry
    n = np.shape(tr.nodes)[0] if np.ndim(tr.nodes) == 2 else -1
    if np.ndim(tr.nodes) != 2 or np.shape(tr.nodes)[1] != 2 or n < 4:
        raise RepartitionError(
            f"repartition transfer: nodes has shape {list(np.shape(tr.nodes))}, expected [n >= 4, 2]"
        )
    for key in ("u", "v", "a"):
        arr = getattr(tr, key)
        if np.shape(arr) != (n, 2):
            raise RepartitionError(
                f"repartition transfer: {key} has shape {list(np.shape(arr))}, expected [{n}, 2] (one row per node)"
            )
    for key in ("nodes", "u", "v", "a"):
        if not np.all(np.isfinite(np.asarray(getattr(tr, key), dtype=float))):
            raise RepartitionError(f"repartition transfer: {key} holds values that are not finite")
    x = np.asarray(tr.nodes, dtype=float)
    tol = 1e-9 * g.Lx
    out = (
        (x[:, 0] < g.x0 - tol) | (x[:, 0] > g.x0 + g.Lx + tol) | (x[:, 1] < g.y0 - tol) | (x[:, 1] > g.y0 + g.Ly + tol)
    )
    if np.any(out):
        k = int(np.flatnonzero(out)[0])
        raise RepartitionError(
            f"repartition transfer: node {k} at {x[k].tolist()} m lies outside the plate "
            f"[{g.x0}, {g.x0 + g.Lx}] x [{g.y0}, {g.y0 + g.Ly}] m"
        )
    conn = np.asarray(tr.conn)
    m = np.shape(tr.elements)[0] if np.ndim(tr.elements) == 1 else -1
    if conn.ndim != 2 or conn.shape != (m, 4) or not np.issubdtype(conn.dtype, np.integer):
        raise RepartitionError(
            f"repartition transfer: conn has shape {list(conn.shape)}, expected [{m}, 4] integer corners per element"
        )
    if conn.size and (conn.min() < 0 or conn.max() >= n):
        raise RepartitionError(f"repartition transfer: conn refers to nodes outside 0 .. {n - 1}")
    ids = np.asarray(tr.elements)
    if np.unique(ids).size != ids.size:
        raise RepartitionError("repartition transfer: an element id appears twice (overlapping elements)")
    lo, hi = x[conn].min(axis=1), x[conn].max(axis=1)
    if np.any(hi - lo <= tol):
        raise RepartitionError("repartition transfer: an element has no area (its corners coincide)")
    cells = _cells(lo, hi, tol)
    if cells is None:  # not one cell each of the grid of their edges: every pair (m^2, bounded by the message size)
        for a in range(0, lo.shape[0], 512):
            inter = np.minimum(hi[a : a + 512, None], hi[None, :]) - np.maximum(lo[a : a + 512, None], lo[None, :])
            overlap = (inter[..., 0] > tol) & (inter[..., 1] > tol)
            overlap[np.arange(overlap.shape[0]), a + np.arange(overlap.shape[0])] = False
            if np.any(overlap):
                p, q = np.argwhere(overlap)[0]
                raise RepartitionError(
                    f"repartition transfer: elements {int(ids[a + p])} and {int(ids[q])} overlap (overlapping elements)"
                )
    else:
        key = cells[2] * (cells[1].size + 1) + cells[3]
        _, first, count = np.unique(key, return_index=True, return_counts=True)
        if np.any(count > 1):
            a = int(first[np.argmax(count > 1)])
            b = int(np.flatnonzero(key == key[a])[1])
            raise RepartitionError(
                f"repartition transfer: elements {int(ids[a])} and {int(ids[b])} overlap (overlapping elements)"
            )
    if tr.step != step:
        raise RepartitionError(f"repartition transfer: made at step {tr.step}, this solver is at step {step}")
    want, _, _ = right_mesh(case)
    want = want[_going(case, tr.x_right)]
    if not np.array_equal(np.sort(ids), want):
        raise RepartitionError(
            f"repartition transfer: elements {np.sort(ids)[:6].tolist()}... are not the {want.size} elements "
            f"[{want.min()} .. {want.max()}] a move to x_right = {tr.x_right} m removes"
        )


def _cells(lo: np.ndarray, hi: np.ndarray, tol: float):
    """(x edges, y edges, column, row) when every axis-aligned element [lo, hi] [m, 2] (m) is one cell of the grid of
    all their edges (a tensor mesh, possibly with cells missing); None otherwise."""
    ex = np.unique(np.round(np.concatenate([lo[:, 0], hi[:, 0]]) / tol)) * tol
    ey = np.unique(np.round(np.concatenate([lo[:, 1], hi[:, 1]]) / tol)) * tol
    ix0 = np.searchsorted(ex, lo[:, 0] - 0.5 * tol)
    iy0 = np.searchsorted(ey, lo[:, 1] - 0.5 * tol)
    ix1 = np.searchsorted(ex, hi[:, 0] - 0.5 * tol)
    iy1 = np.searchsorted(ey, hi[:, 1] - 0.5 * tol)
    if np.all(ix1 == ix0 + 1) and np.all(iy1 == iy0 + 1):
        return ex, ey, ix0, iy0
    return None


def interpolate(tr: Transfer, points: np.ndarray, fields=("u", "v", "a")) -> dict[str, np.ndarray]:
    """FE's field at ``points`` [p, 2] (m) by the bilinear shape functions of the transferred elements (axis-aligned
    quads): {name: [p, 2]}; RepartitionError when a point lies in none of them."""
    x = np.asarray(tr.nodes, dtype=float)
    conn = np.asarray(tr.conn)
    lo, hi = x[conn].min(axis=1), x[conn].max(axis=1)
    pts = np.asarray(points, dtype=float)
    tol = 1e-9 * float(np.max(hi - lo))
    cells = _cells(lo, hi, tol)
    if cells is not None:  # a tensor grid of elements: the cell of each point by bisection
        ex, ey, ix, iy = cells
        owner = -np.ones((ex.size, ey.size), dtype=np.int64)
        owner[ix, iy] = np.arange(lo.shape[0])
        px = np.clip(np.searchsorted(ex, pts[:, 0], side="right") - 1, 0, max(ex.size - 2, 0))
        py = np.clip(np.searchsorted(ey, pts[:, 1], side="right") - 1, 0, max(ey.size - 2, 0))
        e = owner[px, py]
        ok = (e >= 0) & np.all((pts >= lo[np.maximum(e, 0)] - tol) & (pts <= hi[np.maximum(e, 0)] + tol), axis=1)
    else:
        e = np.zeros(pts.shape[0], dtype=np.int64)
        ok = np.zeros(pts.shape[0], dtype=bool)
        for a in range(0, pts.shape[0], 256):
            inside = np.all(
                (pts[a : a + 256, None, :] >= lo[None] - tol) & (pts[a : a + 256, None, :] <= hi[None] + tol), 2
            )
            e[a : a + 256], ok[a : a + 256] = np.argmax(inside, axis=1), inside.any(axis=1)
    if pts.shape[0] and not np.all(ok):
        k = int(np.flatnonzero(~ok)[0])
        raise RepartitionError(
            f"repartition transfer: the elements do not cover the new PD point at {pts[k].tolist()} m"
        )
    s = (pts - lo[e]) / (hi[e] - lo[e])  # in [0, 1]^2
    # the corner at each (x, y) extreme of the element: corner weights (1 - s)(1 - t), s (1 - t), s t, (1 - s) t
    cx = x[conn[e]]  # [p, 4, 2]
    at_hi = np.isclose(cx, hi[e][:, None, :], rtol=0, atol=tol)
    wx = np.where(at_hi[..., 0], s[:, None, 0], 1.0 - s[:, None, 0])
    wy = np.where(at_hi[..., 1], s[:, None, 1], 1.0 - s[:, None, 1])
    w = wx * wy  # [p, 4]
    return {f: np.einsum("pk,pkd->pd", w, np.asarray(getattr(tr, f), dtype=float)[conn[e]]) for f in fields}


def _map_state(old_x, old_f, new_x, tr: Transfer, fe_from: float) -> dict[str, np.ndarray]:
    """u, v, a (flat) at ``new_x``: the old solver's value at a node it had (x < ``fe_from``), FE's interpolated
    field elsewhere."""
    idx = match_occurrences(new_x, old_x, 1e-9)  # split nodes' copies by their occurrence
    own = (idx >= 0) & (new_x[:, 0] < fe_from)
    out = {f: np.zeros_like(new_x) for f in ("u", "v", "a")}
    for f in out:
        out[f][own] = old_f[f][idx[own]]
    if np.any(~own):
        fe = interpolate(tr, new_x[~own])
        for f in out:
            out[f][~own] = fe[f]
    return {f: v.ravel() for f, v in out.items()}


#: half-width (m, in horizons) of the strip around the moved zone whose operator gives its critical step
STRIP_DELTAS = 4.0


def strip_operator(j, x_center: float, half_width: float):
    """(lumped mass (kg per dof), stiffness (N/m, csr, sorted)) of the monolithic junction ``j``'s operator at rest
    restricted to the nodes within ``half_width`` (m; plus a quarter PD cell, so that a column on the boundary is in
    or out alike wherever the strip lies) of x = ``x_center`` (m), in the junction's node order."""
    import scipy.sparse as sp

    from pdfe.solvers.plate.pd import PlateBonds, dofs_of, stiffness_matrix
    from pdfe.solvers.plate.pmb import BROKEN

    near = np.flatnonzero(np.abs(j.x[:, 0] - x_center) <= half_width + 0.25 * j.dx)
    d = dofs_of(near)
    # the intact bonds' tangent of the PMB nodes near the strip only (every bond of a strip node is among them): the
    # PMB's nodes are ordered by x and its bonds by i, so those nodes and their bonds are ranges
    reach = half_width + 1.5 * float(j.bonds.length.max())
    px = j.pmb_x[:, 0]
    if np.any(np.diff(px) < 0) or np.any(np.diff(j.bonds.i) < 0):
        raise RuntimeError("the band's PMB nodes are not ordered by x or its bonds not by their first node")
    c0, c1 = int(np.searchsorted(px, x_center - reach)), int(np.searchsorted(px, x_center + reach, side="right"))
    b0, b1 = np.searchsorted(j.bonds.i, [c0, c1])
    sel = b0 + np.flatnonzero(((j.states[b0:b1] & BROKEN) == 0) & (j.bonds.j[b0:b1] < c1))
    b = j.bonds.subset(sel)
    kb = stiffness_matrix(PlateBonds(b.i - c0, b.j - c0, b.xi, b.length, b.beta, b.g), j.c, j.volume, c1 - c0)
    t_d = sp.csr_matrix(j.tie[2 * c0 : 2 * c1][:, d])  # the tie's rows that the strip's bonds reach
    k = sp.csr_matrix(j.K_fe[d][:, d] + j.K_zone[d][:, d] + t_d.T @ kb @ t_d)
    k.sum_duplicates()
    k.sort_indices()
    return j.mass[d], k


def strip_critical_step(j, x_center: float, half_width: float) -> float:
    """2 / omega_max (s) of :func:`strip_operator` (every dof free): a zone's own highest mode (it is local, a few
    cells wide; by interlacing the strip's omega_max is at most the whole operator's)."""
    from pdfe.solvers.integrators.dt_cache import critical_time_step_cached

    mass, k = strip_operator(j, x_center, half_width)
    return critical_time_step_cached(mass, k, np.ones(mass.size, dtype=bool))


#: two strips are translates when their operators agree to this relative tolerance (structure exactly)
TRANSLATE_RTOL = 1e-11


def same_operator(a, b, rtol: float = TRANSLATE_RTOL) -> bool:
    """Whether two (mass, stiffness) pairs of :func:`strip_operator` are one operator (a translate of the other): the
    values within ``rtol`` of the largest (entries below that dropped: a sum that cancels is 0 in one strip and
    1e-20 in the other), the same sparsity (their critical steps then agree to about rtol)."""
    (ma, ka), (mb, kb) = a, b
    if ma.shape != mb.shape or ka.shape != kb.shape:
        return False
    scale_k, scale_m = float(np.max(np.abs(ka.data), initial=0.0)), float(np.max(ma, initial=0.0))
    if np.any(np.abs(ma - mb) > rtol * scale_m):
        return False
    kept = []
    for k in (ka, kb):
        k = k.copy()
        k.data[np.abs(k.data) <= rtol * scale_k] = 0.0
        k.eliminate_zeros()
        kept.append(k)
    ka, kb = kept
    if ka.nnz != kb.nnz or not (np.array_equal(ka.indptr, kb.indptr) and np.array_equal(ka.indices, kb.indices)):
        return False
    return bool(np.all(np.abs(ka.data - kb.data) <= rtol * scale_k))


def moved_critical_step(dt_critical: float, case, new_case) -> float:
    """The critical step (s) of the band after a move: the old one (both zones' and the interior's) or the new right
    zone's from its strip (:func:`strip_critical_step`), whichever is smaller; a move to the edge removes the right
    zone and keeps the old value. When the new strip's operator is the old band's translated (:func:`same_operator`,
    checked: a move by whole FE elements, as the rule makes them), its critical step is the old strip's, without an
    eigenvalue solve. Computed alike by both sides (the same operator, the same cache)."""
    from pdfe.cases.loader import case_digest
    from pdfe.solvers.integrators.dt_cache import critical_time_step_cached
    from pdfe.solvers.plate.factory import fracture_junction

    key = (case_digest(new_case), dt_critical)
    if key not in _MOVED_DT:  # both sides of an in-process pair ask for it
        j = fracture_junction(new_case)
        strip = math.inf
        if j.x_b is not None:
            op = strip_operator(j, j.x_b, STRIP_DELTAS * case.delta)
            old = _STRIPS.get(case_digest(case))
            if old is not None and same_operator(old[0], op):
                strip = old[1]
            else:
                strip = critical_time_step_cached(op[0], op[1], np.ones(op[0].size, dtype=bool))
            while len(_STRIPS) >= 4:
                _STRIPS.pop(next(iter(_STRIPS)))
            _STRIPS[key[0]] = (op, strip)
        while len(_MOVED_DT) >= 8:
            _MOVED_DT.pop(next(iter(_MOVED_DT)))
        _MOVED_DT[key] = min(dt_critical, strip)
    return _MOVED_DT[key]


#: case digest of a band -> (its right strip's operator, its critical step (s)): the band before the next move's
_STRIPS: dict[str, tuple] = {}
_MOVED_DT: dict[tuple, float] = {}


def _bond_keys(case, x: np.ndarray, bonds) -> np.ndarray:
    """One int64 per bond from its two end points' positions on the plate's half-cell lattice."""
    g, h = case.geometry, 0.5 * case.pd.dx
    ij = np.rint((x - [g.x0, g.y0]) / h).astype(np.int64)
    if ij.min() < 0 or ij[:, 0].max() >= 1 << 15 or ij[:, 1].max() >= 1 << 16:
        raise RepartitionError("repartition: the plate holds more than 16,000 PD cells along x or 32,000 along y")
    pk = (ij[:, 0] << 16) | ij[:, 1]  # < 2^31
    return (pk[bonds.i] << 31) | pk[bonds.j]


def accept(pd, case, tr: Transfer):
    """Phase 2 (PD): check the transfer (:func:`check_transfer`), build the PD solver of the new band and give it
    the state (module docstring). Returns (the new solver, the new case); ``pd`` is left unchanged."""
    from pdfe.solvers.plate.factory import fracture_junction, fracture_side

    if getattr(pd, "trial_pending", False):
        raise RepartitionError(f"repartition: {pd.name} has a trial step pending: commit() or rollback() first")
    old_lay, _ = _check_move(case, tr.x_right)
    check_transfer(case, tr, pd.committed_step())
    new_case = band_case(case, tr.x_right)
    new = attach(
        fracture_side(new_case, "pd", pd.name, moved_critical_step(pd.dt_critical, case, new_case)), new_case, "pd"
    )
    j0, j1 = fracture_junction(case), fracture_junction(new_case)
    st = pd.export_state()
    n0 = pd.x.shape[0]
    old_f = {f: st[f].reshape(n0, 2) for f in ("u", "v", "a")}
    mapped = _map_state(pd.x, old_f, new.x, tr, old_lay.x_b - 1e-9 * case.pd.dx)
    # broken bonds by their two end points (on the half-cell lattice), the old PMB's to the new one's
    b0 = np.asarray(st["bonds"]) == 1.0
    if j0.grid_bond is not None and j1.grid_bond is not None:  # both ranges of the whole grid's bonds: by index
        g0 = j0.grid_bond[b0]  # increasing
        bonds1 = np.zeros(j1.bonds.n)
        if g0.size:
            pos = np.minimum(np.searchsorted(g0, j1.grid_bond), g0.size - 1)
            bonds1 = (g0[pos] == j1.grid_bond).astype(np.float64)
    else:
        k0 = _bond_keys(case, j0.pmb_x, j0.bonds)[b0]
        bonds1 = np.isin(_bond_keys(case, j1.pmb_x, j1.bonds), k0).astype(np.float64)
    state = new.export_state()
    state.update(
        u=mapped["u"], v=mapped["v"], a=mapped["a"], scalars=np.array([float(st["scalars"][0]), 0.0]), bonds=bonds1
    )
    state["fracture"] = np.asarray(st["fracture"], dtype=float).copy()
    new.import_state(state)
    return new, new_case


def commit(fe, case, tr: Transfer):
    """Phase 3 (FE): the FE solver without the transferred elements, its new first column x_b from its shape
    functions, every other node's state kept. Returns (the new solver, the new case); ``fe`` is left unchanged."""
    from pdfe.solvers.plate.factory import fracture_side

    old_lay, _ = _check_move(case, tr.x_right)
    check_transfer(case, tr, fe.committed_step())
    new_case = band_case(case, tr.x_right)
    new = attach(
        fracture_side(new_case, "fe", fe.name, moved_critical_step(fe.dt_critical, case, new_case)), new_case, "fe"
    )
    st = fe.export_state()
    n0 = fe.x.shape[0]
    old_f = {f: st[f].reshape(n0, 2) for f in ("u", "v", "a")}
    # every node the old FE had keeps its state; the new column x_b (new coordinates) takes the interpolation
    mapped = _map_state(fe.x, old_f, new.x, tr, math.inf)
    state = new.export_state()
    state.update(u=mapped["u"], v=mapped["v"], a=mapped["a"], scalars=np.array([float(st["scalars"][0]), 0.0]))
    new.import_state(state)
    return new, new_case


def settle(fe, pd, w_fe: np.ndarray, w_pd: np.ndarray, send: str = "zone_force", recv: str = "zone_force_in"):
    """Both solvers' committed acceleration and strain energy for the new partition at their committed state:
    each side's own partial force on the shared columns, exchanged (``w_fe``: PD's output onto FE's input, ``w_pd``
    the other way, as the coupled step maps them), then a = M^-1 (f_ext + f_int) of each side's operator."""
    from pdfe.protocols.wire import map_interface

    f_fe, f_pd = settle_force(fe, send), settle_force(pd, send)
    fe.set_interface(recv, map_interface(w_fe, f_pd))
    pd.set_interface(recv, map_interface(w_pd, f_fe))
    settle_acceleration(fe)
    settle_acceleration(pd)


def settle_force(solver, layer: str = "zone_force") -> np.ndarray:
    """The solver's own partial internal force (N, [n_layer, 2]) on its force output ``layer`` at the committed u."""
    u = np.array(solver.u, dtype=float)
    if hasattr(solver, "column_force"):
        return solver.column_force(u).reshape(-1, 2)
    return solver._own_force(layer, u)


def settle_acceleration(solver) -> None:
    """a_n = M^-1 (f_ext(t_n) + f_int(u_n)) (m/s^2) and the strain energy of the committed state, breaking nothing."""
    c = solver._c
    solver._load_at(solver.t)
    if hasattr(solver, "column_force"):  # the PD side: the PMB with a copy of the committed bond states
        f = np.empty(c.u.size)
        f, (e, _, _) = solver._internal(np.ascontiguousarray(c.u), solver._st_c.copy(), f)
        solver._f_int = f
        solver._finish(c)
        c.strain = e
    else:
        solver._accel(c)


#: x_right on the wire for "PD to the plate's right edge" (the protocol's numbers are finite)
EDGE = 1e300


def _become(old, new) -> None:
    """Make ``old`` the solver ``new`` (one attribute dict for both): whoever holds ``old`` (a request handler, a
    transport, the manager in process) now holds the solver after the move. ``old`` keeps its class, which must be
    ``new``'s or a subclass of it (a solver a user or a test instruments by subclassing keeps its behaviour)."""
    if not isinstance(old, type(new)):
        raise RepartitionError(
            f"repartition: the rebuilt solver is a {type(new).__name__}, and {type(old).__name__} is not one"
        )
    old.__dict__ = new.__dict__


def attach(solver, case, side: str):
    """Give a band case's solver ("fe" or "pd" side) its :class:`Repartitioner` (capability ``repartition``); a case
    without a band (PD to the right edge) gets none. Returns the solver."""
    if case.coupling.x_interface_right is not None:
        solver.repartitioner = Repartitioner(solver, case, side)
    return solver


class Repartitioner:
    """One solver's side of the protocol op ``repartition`` (capability ``repartition``; docs/protocol.md): the
    solver of ``side`` ("fe" or "pd") of the band case ``case``. :meth:`handle` runs a phase; a refusal
    (:class:`RepartitionError`) changes nothing."""

    def __init__(self, solver, case, side: str):
        self.solver, self.case, self.side = solver, case, side
        self.unsettled = False

    def handle(self, phase: str, x_right: float, arrays: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], float]:
        """(the reply's arrays, the band's right interface after the phase (m; :data:`EDGE`: the right edge))."""
        s, case = self.solver, self.case
        x = math.inf if x_right >= EDGE else float(x_right)
        cur = case.coupling.x_interface_right
        if phase == "settle":
            if not self.unsettled:
                raise RepartitionError("repartition settle: no move to settle (accept or commit first)")
            (layer_in,) = [n for n, li in s.layer_info.items() if li.role == "input" and li.quantity == "force"]
            s.set_interface(layer_in, arrays["force"])
            settle_acceleration(s)
            self.unsettled = False
            return {}, EDGE if cur is None else cur
        want = {"offer": "fe", "commit": "fe", "accept": "pd"}[phase]
        if self.side != want:
            raise RepartitionError(f"repartition {phase!r} is the {want.upper()} side's phase; this is the {self.side}")
        if self.unsettled:
            raise RepartitionError("repartition: the last move is not settled yet (phase 'settle' first)")
        if phase == "offer":
            tr = offer(s, case, x)
            out = tr.arrays()
            out["elements"] = out["elements"].astype(np.float64)
            out["conn"] = out["conn"].astype(np.float64)
            return out, x_right
        tr = transfer_of(arrays, x, s.committed_step())
        new, new_case = (accept if phase == "accept" else commit)(s, case, tr)
        (layer_out,) = [n for n, li in new.layer_info.items() if li.role == "output" and li.quantity == "force"]
        _become(s, new)
        rp = getattr(s, "repartitioner", None)  # the rebuilt solver's own (None once PD reaches the edge)
        if rp is not None:
            rp.solver, rp.unsettled = s, True
        else:  # no further move; settle still comes
            s.repartitioner = self
            self.solver, self.case, self.unsettled = s, new_case, True
        return {"force": settle_force(s, layer_out)}, (EDGE if math.isinf(x) else x)


def transfer_of(arrays: dict[str, np.ndarray], x_right: float, step: int) -> Transfer:
    """A :class:`Transfer` from the op's arrays (float64 on the wire: element ids and corners must be whole)."""
    el, conn = np.asarray(arrays["elements"]), np.asarray(arrays["conn"])
    for name, a in (("elements", el), ("conn", conn)):
        if a.size and (np.any(a != np.round(a)) or np.abs(a).max() > 2**31):
            raise RepartitionError(f"repartition transfer: {name} must hold whole numbers (ids, node indices)")
    return Transfer(
        x_right=x_right,
        step=step,
        elements=el.astype(np.int64),
        conn=conn.astype(np.int64),
        nodes=np.asarray(arrays["nodes"], dtype=float),
        u=np.asarray(arrays["u"], dtype=float),
        v=np.asarray(arrays["v"], dtype=float),
        a=np.asarray(arrays["a"], dtype=float),
    )
