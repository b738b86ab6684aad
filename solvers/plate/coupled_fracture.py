"""A monolithic FE-PD plate whose PD bonds break: the breaking form of the Arlequin and Splice plates.

:class:`CoupledFractureSolver` is :class:`~pdfe.solvers.plate.fracture.FractureSolver`'s velocity Verlet step
(breaking as committed trial state, checkpoints, export / import) on a model whose internal force is

    f(u) = R f_PMB(T u) - K_lin u        (N, flat, the solver's dofs; u in m)

with ``T`` ([2 n_pmb, n dofs], sparse) the displacements of the PMB's nodes from the solver's dofs, ``R``
([n dofs, 2 n_pmb], sparse) where their bond forces act, and ``K_lin`` (N/m) the linear part:

* Arlequin (``solvers.couplings.plate_arlequin``): the PMB's nodes are the PD nodes (T = R^T a selection), their
  bonds weighted 1 - alpha (rows.weight = g c beta V^2 with g the weight), K_lin the alpha-weighted FE quads plus
  the penalty kappa B^T B;
* Splice (``solvers.couplings.plate_splice``): the PMB's nodes are the virtual lattice points in the FE part and
  the PD nodes, T = [N_v; S] (FE shape functions at the virtual points, then the PD dofs), R = T^T (the symmetric
  form: each bond's reaction reaches the FE nodes through N_v^T), K_lin the FE quads.

The bonds are evaluated by the compiled kernel of :mod:`pdfe.solvers.plate.pmb_kernels` (one pass over the
PMB's nodes, one state byte per bond); T and R are two sparse products per evaluation. K_lin is symmetric and
R = T^T, so the strain energy is that of the intact bonds plus u.K_lin u / 2 and velocity Verlet conserves the
discrete energy up to the bonds' breaking (docs/fracture.md, "Arlequin and Splice with breaking bonds").
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from pdfe.solvers.integrators.lumped import matvec_add
from pdfe.solvers.integrators.reductions import dot
from pdfe.solvers.plate.fracture import FractureSolver


def _csr(a) -> sp.csr_matrix:
    m = sp.csr_matrix(a, dtype=float)
    m.sort_indices()
    return m


class CoupledFractureSolver(FractureSolver):
    """Velocity Verlet on M a = f_ext + R f_PMB(T u) - K_lin u with breaking bonds (module docstring).

    Parameters beyond :class:`~pdfe.solvers.plate.fracture.FractureSolver`'s (``pmb``, ``states``,
    ``bond_weight`` of the PMB's nodes): ``tie`` T, ``react`` R, ``linear`` K_lin (N/m), ``pmb_node`` (for each
    of this solver's nodes the PMB node whose damage it reports, -1: none, damage 0). ``stiffness`` (N/m, not used
    by the step) is the model's tangent at rest: it sets the critical step unless ``dt_critical`` is given.
    """

    def __init__(self, *, tie, react, linear, pmb_node: np.ndarray, **kw):
        self.tie, self.react, self.k_lin = _csr(tie), _csr(react), _csr(linear)
        self.pmb_node = np.asarray(pmb_node, dtype=np.int64)
        n_p2 = 2 * kw["pmb"].rows.n_nodes
        if self.tie.shape[0] != n_p2 or self.react.shape[1] != n_p2:
            raise ValueError(f"tie must be [{n_p2}, n dofs] and react [n dofs, {n_p2}] (the PMB's {n_p2 // 2} nodes)")
        self._up = np.zeros(n_p2)
        self._fp = np.zeros(n_p2)
        self._lin = np.zeros(self.k_lin.shape[0])
        super().__init__(**kw)
        n = self.mass.size
        if self.tie.shape[1] != n or self.react.shape[0] != n or self.k_lin.shape != (n, n):
            raise ValueError(f"{self.name}: tie, react and linear must act on this solver's {n} dofs")
        if self.pmb_node.shape != (n // self.dim,):
            raise ValueError(f"{self.name}: pmb_node must give one PMB node (or -1) per solver node")

    def _force_into(self, u: np.ndarray, st_out: np.ndarray, f: np.ndarray) -> tuple[float, float, int]:
        """f(u) (N) into ``f``, the bond states after breaking into ``st_out``: (strain J, dissipated J, broken)."""
        up, fp, lin = self._up, self._fp, self._lin
        up.fill(0.0)
        matvec_add(self.tie, u, up)
        e, d, b = self.pmb.evaluate(up, self._st_c, st_out, fp)
        lin.fill(0.0)
        matvec_add(self.k_lin, u, lin)
        np.negative(lin, out=f)
        matvec_add(self.react, fp, f)
        return e + 0.5 * dot(u, lin), d, b

    def pmb_force(self, u: np.ndarray) -> np.ndarray:
        """Internal forces (N, flat) at displacement u (m) with the committed bonds; breaks nothing."""
        f = np.empty(u.size)
        self._force_into(np.ascontiguousarray(u, dtype=float), self._st_c.copy(), f)
        return f

    def damage(self) -> np.ndarray:
        """phi (-) per node of this solver: its PMB node's (every bond of that node counted, virtual ends too), 0
        on the nodes without one (FE nodes)."""
        phi = super().damage()
        out = np.zeros(self.pmb_node.size)
        has = self.pmb_node >= 0
        out[has] = phi[self.pmb_node[has]]
        return out
