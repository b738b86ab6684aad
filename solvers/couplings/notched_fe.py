"""The FE part of a breaking plate's monolithic coupling (Arlequin, Splice): quads on [x0, x_end] with the notch.

A fracture case's plate (``material.G0``) has its lower-left corner at ``geometry.origin``, free edges, edge
tractions and pre-existing cracks. Its FE part here is a structured scikit-fem ``MeshQuad`` on
[x0, x_end] x [y0, y0 + Ly] (columns x0 + k fe.dx, rows y0 + j fe.dx) whose nodes on a crack are split in an
upper and a lower copy, as the graded fracture junction does (``solvers.couplings.fracture_junction``: elements
below a crack use the lower copy, appended to the nodes), so the crack faces are traction-free in FE.
:func:`notched_fe` assembles it (stiffness weighted per element column, lumped mass), :meth:`NotchedFE.interpolation`
gives the bilinear shape functions at points (a point just above / below a crack takes the copy on its side) and
:meth:`NotchedFE.traction_force` the edge tractions as nodal forces, optionally weighted by alpha(x). SI units.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp


@dataclass
class NotchedFE:
    """Nodes ``x`` [n, 2] (m; split copies appended), ``stiffness`` (N/m), lumped ``mass`` (kg per dof, unweighted),
    the tensor columns ``xs`` and rows ``ys`` (m), ``split`` (upper, lower) node pairs, the scikit-fem mesh."""

    x: np.ndarray
    stiffness: sp.csr_matrix
    mass: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    split: np.ndarray
    mesh: object
    basis: object

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    def interpolation(self, points: np.ndarray) -> sp.csr_matrix:
        """N ([2 n_pts, 2 n], interleaved): u(points) = N u by the bilinear shape functions of the element that holds
        each point (a point on an element edge takes the element above / right of it, clipped to the mesh)."""
        pts = np.asarray(points, dtype=float)
        xs, ys, t = self.xs, self.ys, self.mesh.t
        nx, ny = xs.size - 1, ys.size - 1
        cx, cy = self.x[t, 0].mean(axis=0), self.x[t, 1].mean(axis=0)
        elem = np.full((nx, ny), -1, dtype=np.int64)
        elem[np.searchsorted(xs, cx) - 1, np.searchsorted(ys, cy) - 1] = np.arange(t.shape[1])
        k = np.clip(np.searchsorted(xs, pts[:, 0], side="right") - 1, 0, nx - 1)
        j = np.clip(np.searchsorted(ys, pts[:, 1], side="right") - 1, 0, ny - 1)
        tol = 1e-9 * (xs[-1] - xs[0])
        if np.any(pts[:, 0] < xs[0] - tol) or np.any(pts[:, 0] > xs[-1] + tol):
            raise ValueError("a point to interpolate lies outside the FE part")
        e = elem[k, j]
        xi = (pts[:, 0] - xs[k]) / (xs[k + 1] - xs[k])
        eta = (pts[:, 1] - ys[j]) / (ys[j + 1] - ys[j])
        corners = t[:, e]  # [4, n_pts]
        right = self.x[corners, 0] > (xs[k] + 0.5 * (xs[k + 1] - xs[k]))[None, :]
        top = self.x[corners, 1] > (ys[j] + 0.5 * (ys[j + 1] - ys[j]))[None, :]
        w = np.where(right, xi, 1.0 - xi) * np.where(top, eta, 1.0 - eta)
        n_p = pts.shape[0]
        rows = np.repeat(np.arange(n_p)[None, :], 4, axis=0)
        r = np.concatenate([2 * rows.ravel(), 2 * rows.ravel() + 1])
        c = np.concatenate([2 * corners.ravel(), 2 * corners.ravel() + 1])
        return sp.csr_matrix((np.concatenate([w.ravel(), w.ravel()]), (r, c)), shape=(2 * n_p, 2 * self.n))

    def traction_force(self, case, weight=None) -> tuple[np.ndarray, float]:
        """(f, ramp): the case's edge tractions on this mesh's boundary edges (N per dof), h int sigma w(x) (v . n) ds
        with ``weight`` w(x) (default 1; alpha for Arlequin), and their common ramp time (s)."""
        import skfem as fem

        from pdfe.cases.plate import EDGES

        g, h = case.geometry, case.geometry.h
        trs = case.loading.tractions or []
        ramps = {tr.ramp for tr in trs}
        if len(ramps) > 1:
            raise ValueError(f"edge tractions with different time profiles (ramp {sorted(ramps)} s) are not supported")
        bounds = {"left": g.x0, "right": g.x0 + g.Lx, "bottom": g.y0, "top": g.y0 + g.Ly}
        tol = 1e-9 * g.Lx
        f = np.zeros(2 * self.n)
        for tr in trs:
            axis, _ = EDGES[tr.edge]
            at = bounds[tr.edge]
            facets = self.mesh.facets_satisfying(lambda x, a=axis, v=at: np.abs(x[a] - v) < tol)
            if not facets.size:
                continue
            fb = fem.FacetBasis(self.mesh, self.basis.elem, facets=facets, intorder=6)

            @fem.LinearForm
            def load(v, w, s=tr.sigma):
                wt = 1.0 if weight is None else weight(w.x[0])
                return s * h * wt * (v[0] * w.n[0] + v[1] * w.n[1])

            f += fem.asm(load, fb)
        return f, (ramps.pop() if ramps else 0.0)


def notched_fe(case, x_end: float, column_weight=None) -> NotchedFE:
    """The FE part on [x0, x_end] (m) of a fracture case (module docstring): fe.dx quads, the last column narrower
    when x_end is not a whole number of them from x0 (width > fe.dx / 2), the crack rows split; ``column_weight(xc)``
    weights each element's stiffness by its centroid's x (m). Plane stress with material.nu."""
    import skfem as fem

    from pdfe.solvers.couplings.fracture_junction import _crack_rows, _split_coarse
    from pdfe.solvers.plate.fe import assemble

    g, mat, dxf = case.geometry, case.material, case.fe.dx
    r = (x_end - g.x0) / dxf
    k = int(np.floor(r + 1e-9))
    xs = g.x0 + np.arange(k + 1) * dxf
    if x_end - xs[-1] > 1e-9 * dxf:
        xs = np.append(xs, x_end) if x_end - xs[-1] > 0.5 * dxf else np.append(xs[:-1], x_end)
    else:
        xs[-1] = x_end
    if xs.size < 3:
        raise ValueError(f"the FE part [{g.x0}, {x_end:.6g}] m holds less than 2 elements of fe.dx = {dxf} m")
    nyc = int(round(g.Ly / dxf))
    ys = g.y0 + np.arange(nyc + 1) * (g.Ly / nyc)
    for c in case.cracks or []:  # rows on a crack line hold its y exactly
        ys[np.abs(ys - c.y0) < 1e-9 * dxf] = c.y0
    for k, c in enumerate(case.cracks or []):
        on_row = c.y0 == c.y1 and np.any(np.abs(ys - c.y0) < 1e-9 * dxf)
        if min(c.x0, c.x1) <= x_end and not on_row:
            raise ValueError(
                f"cracks[{k}] ({c.x0}, {c.y0}) -> ({c.x1}, {c.y1}) reaches the FE part [{g.x0}, {x_end:.6g}] m but "
                f"does not run along a row of its mesh (y = {g.y0} + j fe.dx, fe.dx = {dxf} m): move "
                "coupling.x_interface or the crack, or choose fe.dx to put a row on it"
            )
    lay = SimpleNamespace(xs_c=xs, ys_c=ys, crack_rows=_crack_rows(case, ys, x_end + 1e-9 * dxf))
    mesh0 = fem.MeshQuad.init_tensor(xs, ys)
    p, t, split = _split_coarse(case, mesh0.p, mesh0.t, lay)
    mesh = fem.MeshQuad(np.ascontiguousarray(p), np.ascontiguousarray(t))
    K, M, basis = assemble(mesh, mat.E, mat.rho, g.h, mat.nu, column_weight=column_weight)
    return NotchedFE(p.T.copy(), K, np.asarray(M.sum(axis=1)).ravel(), xs, ys, split, mesh, basis)
