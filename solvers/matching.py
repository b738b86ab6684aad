"""Node matching: which nodes of two node sets ``[n, dim]`` lie at the same place.

The one place that pairs nodes by position, for any dimension: the metrics (a coupled subdomain
against a reference on the same grid), the plots and the reproduction scripts ask here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def as_nodes(x: np.ndarray) -> np.ndarray:
    """Coordinates as a float array [n, dim] (m); a 1D array of positions is [n, 1]."""
    a = np.asarray(x, dtype=float)
    return a[:, None] if a.ndim == 1 else a


def match_nodes(x_a: np.ndarray, x_b: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib), ia increasing, of the nodes of ``x_a`` that have a node of ``x_b`` within
    ``tol`` (m, Euclidean distance), each paired with its nearest one.

    ``x_a``, ``x_b``: coordinates (m), ``[n, dim]`` with the same dim (or 1D arrays of positions).
    Raises ValueError naming the shapes when the dimensions differ or ``tol`` is not positive.
    """
    a, b = as_nodes(x_a), as_nodes(x_b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"node sets {list(a.shape)} and {list(b.shape)} must both be [n, dim] with the same dim")
    if not tol > 0:
        raise ValueError(f"tol = {tol!r} m: the matching tolerance must be positive")
    empty = np.zeros(0, dtype=np.int64)
    if a.shape[0] == 0 or b.shape[0] == 0:
        return empty, empty
    dist, ib = cKDTree(b).query(a, k=1, distance_upper_bound=tol)
    ia = np.flatnonzero(dist <= tol)
    return ia.astype(np.int64), ib[ia].astype(np.int64)


def lattice_occurrences(x: np.ndarray, tol: float) -> np.ndarray:
    """[n, dim + 1] int64: the nodes ``x`` [n, dim] (m) rounded to a lattice of ``tol`` (m), and which occurrence
    of that lattice point each node is (0, 1, ... in the order of ``x``: a node split by a crack is listed twice)."""
    k = np.round(as_nodes(x) / tol).astype(np.int64)
    order = np.lexsort((np.arange(k.shape[0]), *k.T[::-1]))
    ks = k[order]
    start = np.ones(ks.shape[0], dtype=bool)
    start[1:] = np.any(ks[1:] != ks[:-1], axis=1)
    first = np.maximum.accumulate(np.where(start, np.arange(ks.shape[0]), 0))
    occ = np.empty(k.shape[0], dtype=np.int64)
    occ[order] = np.arange(ks.shape[0]) - first
    return np.column_stack([k, occ])


def match_occurrences(x_new: np.ndarray, x_old: np.ndarray, tol: float) -> np.ndarray:
    """For each node of ``x_new`` [n, dim] (m) the index of the node of ``x_old`` at the same place (both on the
    lattice of ``tol`` m) and of the same occurrence (a node listed twice matched first with first, second with
    second), -1 where ``x_old`` has none. For node sets that change between two descriptions of one solver (an
    adaptive band's moves), where :func:`match_nodes` would pair both copies of a split node with one."""
    a, b = lattice_occurrences(x_old, tol), lattice_occurrences(x_new, tol)
    if not a.shape[0]:
        return np.full(b.shape[0], -1, dtype=np.int64)
    ab = np.vstack([a, b])  # one label per distinct row (a lexsort: np.unique(axis=0) is several times slower)
    order = np.lexsort(ab.T[::-1])
    s = ab[order]
    new = np.ones(s.shape[0], dtype=bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    ids = np.empty(s.shape[0], dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    ia, ib = ids[: a.shape[0]], ids[a.shape[0] :]
    order = np.argsort(ia)
    pos = np.clip(np.searchsorted(ia[order], ib), 0, ia.size - 1)
    return np.where(ia[order][pos] == ib, order[pos], -1).astype(np.int64)
