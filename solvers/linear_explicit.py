"""Explicit central-difference (velocity-Verlet) integrator for lumped-mass linear bar models.

Every built-in model (FE bar, PD bar, Arlequin blend, Splice) reduces to

    M a = -K u + f_ext,      M diagonal (kg), K sparse (N/m),

with some nodes fixed (u = 0), some prescribed by a drive u(t), and some prescribed through
input layers (Dirichlet data from another solver). This module integrates that system and
implements the :class:`protocols.Solver` lifecycle on it, so the models only assemble M and K.

One step n -> n+1 (dt in s):

    v_half  = v_n + dt/2 a_n
    u_{n+1} = u_n + dt v_half          (prescribed nodes: their given value)
    a_{n+1} = M^-1 (f_ext - K u_{n+1}) (zero on fixed and prescribed nodes)
    v_{n+1} = v_half + dt/2 a_{n+1}     (prescribed nodes: (u_{n+1} - u_n) / dt)

Free-node displacements at n+1 depend only on the state at n, so output layers made of free
nodes do not depend on this step's input data (``explicit_interface = True``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from protocols.solver_api import CallOrderError, LayerInfo, Solver, SolverInfo, SubdomainInfo
from solvers.stability import check_time_step, critical_time_step

try:  # in-place CSR mat-vec without scipy's Python dispatch (a few us per call on small bars)
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover - scipy layout changed
    _csr_matvec = None


@dataclass(frozen=True)
class Drive:
    """A node whose displacement follows ``u(t)`` (m), with velocity ``du(t)`` (m/s)."""

    node: int
    u: Callable[[float], float]
    du: Callable[[float], float]


@dataclass
class _State:
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    strain: float = 0.0


class History:
    """Per-commit record of probe displacements (m) and energies (J), grown by doubling."""

    def __init__(self, n_probes: int, capacity: int = 1024):
        self._n = 0
        self._step = np.empty(capacity, dtype=np.int64)
        self._t = np.empty(capacity)
        self._u = np.empty((capacity, n_probes))
        self._kin = np.empty(capacity)
        self._strain = np.empty(capacity)

    def append(self, step: int, t: float, u: np.ndarray, kinetic: float, strain: float) -> None:
        """Add one row (called once per commit)."""
        if self._n == self._t.size:
            self._grow()
        i = self._n
        self._step[i] = step
        self._t[i] = t
        self._u[i] = u
        self._kin[i] = kinetic
        self._strain[i] = strain
        self._n = i + 1

    def reserve(self, rows: int) -> None:
        """Pre-allocate room for ``rows`` more rows (avoids re-allocation in long runs)."""
        while self._t.size < self._n + rows:
            self._grow(self._n + rows)

    def _grow(self, new: int | None = None) -> None:
        new = max(new or 0, 2 * self._t.size)
        for name in ("_step", "_t", "_u", "_kin", "_strain"):
            old = getattr(self, name)
            arr = np.empty((new,) + old.shape[1:], dtype=old.dtype)
            arr[: self._n] = old[: self._n]
            setattr(self, name, arr)

    def truncate(self, rows: int) -> None:
        """Forget every row from ``rows`` on."""
        self._n = min(self._n, rows)

    def since(self, first_row: int = 0) -> dict[str, np.ndarray]:
        """Rows from ``first_row`` on, as copies: step, t, probes, kinetic, strain."""
        s = slice(first_row, self._n)
        return {
            "step": self._step[s].copy(),
            "t": self._t[s].copy(),
            "probes": self._u[s].copy(),
            "kinetic": self._kin[s].copy(),
            "strain": self._strain[s].copy(),
        }

    def __len__(self) -> int:
        return self._n


class LinearExplicitSolver(Solver):
    """A lumped-mass linear model integrated by central differences, behind the solver lifecycle.

    Parameters
    ----------
    kind, name: identification reported by :meth:`describe`.
    x: node coordinates (m).
    mass: lumped nodal masses (kg); must be > 0 on every node that moves.
    stiffness: sparse stiffness (N/m), square, n x n.
    dt: time step (s); refused if above the critical one of the free nodes.
    fixed: indices held at u = 0.
    layers: ``{name: (role, node indices)}``; input layers are prescribed by ``set_interface``.
    drive: optional prescribed end motion.
    u0, v0: initial displacement (m) and velocity (m/s); default zero.
    probes: node indices whose displacement is recorded at every commit.
    subdomains: ``{name: (model, node indices)}`` for output (default: all nodes, model=kind).
    f_ext: constant external nodal forces (N), default zero.
    """

    def __init__(
        self,
        *,
        kind: str,
        name: str,
        x: np.ndarray,
        mass: np.ndarray,
        stiffness: sp.spmatrix,
        dt: float,
        fixed: np.ndarray | list[int] = (),
        layers: Mapping[str, tuple[str, np.ndarray]] | None = None,
        drive: Drive | None = None,
        u0: np.ndarray | None = None,
        v0: np.ndarray | None = None,
        probes: list[int] | None = None,
        subdomains: Mapping[str, tuple[str, np.ndarray]] | None = None,
        f_ext: np.ndarray | None = None,
        dt_critical: float | None = None,
    ):
        self.kind, self.name = kind, name
        self.x = np.ascontiguousarray(x, dtype=float)
        n = self.x.size
        self.mass = np.ascontiguousarray(mass, dtype=float)
        k = sp.csr_matrix(stiffness, dtype=float)
        k.sort_indices()
        if k.shape != (n, n) or self.mass.shape != (n,):
            raise ValueError(f"{name}: mass {self.mass.shape} and stiffness {k.shape} do not match {n} nodes")
        self.stiffness = k
        self.dt = float(dt)
        self.fixed = np.unique(np.asarray(fixed, dtype=np.int64))
        self.drive = drive
        self.layer_info: dict[str, LayerInfo] = {}
        self._layer_slices: dict[str, slice] = {}
        layers = dict(layers or {})

        # prescribed nodes: drive first, then input layers, in one index array and value buffer
        presc: list[int] = [drive.node] if drive is not None else []
        for lname, (role, nodes) in layers.items():
            nodes = np.asarray(nodes, dtype=np.int64)
            if role not in ("input", "output"):
                raise ValueError(f"{name}: layer {lname!r} has role {role!r}; valid: 'input', 'output'")
            self.layer_info[lname] = LayerInfo(role=role, nodes=nodes.tolist(), x=self.x[nodes].tolist())
            if role == "input":
                self._layer_slices[lname] = slice(len(presc), len(presc) + nodes.size)
                presc.extend(nodes.tolist())
        self._presc_idx = np.asarray(presc, dtype=np.int64)
        if np.unique(self._presc_idx).size != self._presc_idx.size or np.intersect1d(self._presc_idx, self.fixed).size:
            raise ValueError(f"{name}: a node is prescribed twice (drive, input layers and fixed nodes overlap)")
        self._layer_nodes = {ln: np.asarray(li.nodes, dtype=np.int64) for ln, li in self.layer_info.items()}

        moving = np.ones(n, dtype=bool)
        moving[self.fixed] = False
        free = moving.copy()
        free[self._presc_idx] = False
        self.free = free
        if np.any(self.mass[free] <= 0):
            bad = int(np.flatnonzero(free & (self.mass <= 0))[0])
            raise ValueError(f"{name}: node {bad} at x = {self.x[bad]:.6g} m moves but has mass {self.mass[bad]:.3g} kg")
        # K u = K_A u + K_B u_in: K_B holds the columns of input-layer nodes, so the bulk of the
        # force (K_A u) can be computed before the interface data of a step has arrived
        self._in_idx = self._presc_idx[1:] if drive is not None else self._presc_idx
        in_mask = np.zeros(n, dtype=bool)
        in_mask[self._in_idx] = True
        self._k_a = sp.csr_matrix(k.multiply((~in_mask).astype(float)[None, :]))
        self._k_a.eliminate_zeros()
        self._k_a.sort_indices()
        self._k_b = sp.csr_matrix(k.tocsc()[:, self._in_idx])
        self._k_b.sort_indices()
        self._in_off = 1 if drive is not None else 0
        outputs = [np.asarray(nodes) for ln, (role, nodes) in layers.items() if role == "output"]
        self._explicit_interface = not any(np.isin(o, self._in_idx).any() for o in outputs)
        # rows of K_B for each output layer: its next displacements can be computed from them
        # alone as soon as the input data has arrived (see early_output)
        self._k_b_rows = {
            ln: sp.csr_matrix(self._k_b[np.asarray(nodes, dtype=np.int64)])
            for ln, (role, nodes) in layers.items() if role == "output"
        }
        for kb in self._k_b_rows.values():
            kb.sort_indices()
        self._neg_inv_m = np.zeros(n)
        self._neg_inv_m[free] = -1.0 / self.mass[free]
        self.dt_critical = float(dt_critical) if dt_critical is not None else critical_time_step(self.mass, k, free)
        check_time_step(self.dt, self.dt_critical, f"{kind} solver {name!r}")

        self.f_ext = None if f_ext is None else np.asarray(f_ext, dtype=float)
        u_init = np.zeros(n) if u0 is None else np.array(u0, dtype=float)
        v_init = np.zeros(n) if v0 is None else np.array(v0, dtype=float)
        u_init[self.fixed] = 0.0
        v_init[self.fixed] = 0.0
        if drive is not None:
            u_init[drive.node] = drive.u(0.0)
            v_init[drive.node] = drive.du(0.0)
        self._c = _State(u_init, v_init, np.zeros(n))
        self._tr = _State(np.zeros(n), np.zeros(n), np.zeros(n))
        self._f = np.zeros(n)
        self._tmp = np.zeros(n)
        self._presc_vals = self._c.u[self._presc_idx].copy()
        self._accel(self._c)
        self.step_index = 0
        self.t = 0.0
        self._trial = False
        self._phase = 0
        self.probes = np.asarray(probes or [], dtype=np.int64)
        self.history = History(self.probes.size)
        self._record()
        self.subdomains = {
            sname: SubdomainInfo(model=model, nodes=np.asarray(nodes, dtype=np.int64).tolist())
            for sname, (model, nodes) in (subdomains or {kind: (kind, np.arange(n))}).items()
        }

    # -- numerics ---------------------------------------------------------------------------
    @staticmethod
    def _matvec_add(k: sp.csr_matrix, x: np.ndarray, out: np.ndarray) -> None:
        """out += k @ x without temporaries."""
        if _csr_matvec is not None:
            _csr_matvec(k.shape[0], k.shape[1], k.indptr, k.indices, k.data, x, out)
        else:  # pragma: no cover
            out += k @ x

    def _interior_force(self, u: np.ndarray) -> None:
        """f = K_A u (N): the force of every node from all but the input-layer displacements."""
        self._f.fill(0.0)
        self._matvec_add(self._k_a, u, self._f)

    def _accel(self, s: _State, interior_done: bool = False) -> None:
        if not interior_done:
            self._interior_force(s.u)
        f = self._f
        if self._in_idx.size:
            self._matvec_add(self._k_b, s.u[self._in_idx], f)
        s.strain = 0.5 * float(np.dot(s.u, f))
        if self.f_ext is not None:
            np.subtract(f, self.f_ext, out=f)
        np.multiply(f, self._neg_inv_m, out=s.a)

    # -- lifecycle --------------------------------------------------------------------------
    def describe(self) -> SolverInfo:
        return SolverInfo(
            kind=self.kind,
            name=self.name,
            x=self.x.tolist(),
            layers=self.layer_info,
            subdomains=self.subdomains,
            dt=self.dt,
            dt_critical=self.dt_critical if math.isfinite(self.dt_critical) else 1e300,
            step_index=self.step_index,
            t=self.t,
            explicit_interface=self._explicit_interface,
        )

    def set_interface(self, layer: str, values: np.ndarray) -> None:
        sl = self._layer_slices.get(layer)
        if sl is None:
            valid = sorted(self._layer_slices)
            raise KeyError(f"{self.name}: {layer!r} is not an input layer; valid input layers: {valid}")
        self._presc_vals[sl] = values  # numpy checks the length

    def step(self) -> None:
        self.predict()
        self.interior()
        self.correct()

    # The three phases of step(), used by the peer-to-peer coupling path to overlap the
    # exchange of interface data with the bulk of the force computation:
    #   predict()  -> output layers hold their t_{n+1} values (explicit: free nodes)
    #   interior() -> K_A u_{n+1}, independent of this step's input data
    #   correct()  -> input data applied, K_B u_in added, a_{n+1} and v_{n+1}
    def predict(self) -> None:
        """Trial displacements at t_{n+1} of all non-input nodes (m) from the committed state."""
        c, tr, dt = self._c, self._tr, self.dt
        np.multiply(c.a, 0.5 * dt, out=tr.v)
        tr.v += c.v
        np.multiply(tr.v, dt, out=tr.u)
        tr.u += c.u
        if self.drive is not None:
            self._presc_vals[0] = self.drive.u(self.t + dt)
            tr.u[self.drive.node] = self._presc_vals[0]
        self._phase = 1

    def interior(self) -> None:
        """Bulk of the internal force, K_A u_{n+1} (N); call after :meth:`predict`."""
        self._interior_force(self._tr.u)
        self._phase = 2

    def correct(self) -> None:
        """Apply the input-layer data, finish a_{n+1}, v_{n+1}; the trial step is complete."""
        c, tr, dt = self._c, self._tr, self.dt
        if self._phase != 2:
            raise CallOrderError(f"{self.name}: correct() needs predict() and interior() first")
        if self._in_idx.size:
            tr.u[self._in_idx] = self._presc_vals[self._in_off :]
        self._accel(tr, interior_done=True)
        np.multiply(tr.a, 0.5 * dt, out=self._tmp)
        tr.v += self._tmp
        if self._presc_idx.size:
            p = self._presc_idx
            tr.v[p] = (tr.u[p] - c.u[p]) / dt
            if self.drive is not None:
                tr.v[self.drive.node] = self.drive.du(self.t + dt)
        self._phase = 0
        self._trial = True

    def trial_values(self, layer: str) -> np.ndarray:
        """Trial displacements (m) on ``layer`` after :meth:`predict` (a copy)."""
        return self._tr.u[self._layer_nodes[layer]]

    def early_output(self, layer: str) -> np.ndarray:
        """Displacements (m) of output layer ``layer`` at t_{n+2}, from its own rows only.

        Call after :meth:`interior` and :meth:`set_interface` of step n+1. The arithmetic is
        that of correct(); commit(); predict() restricted to the layer's rows (same row sums in
        the same order), so the result is bitwise what the next predict() gives: the direct data
        path sends it before doing the bulk of the step, which shortens the critical path of
        the exchange to a few rows.
        """
        rows = self._layer_nodes[layer]
        dt = self.dt
        hdt = 0.5 * dt
        f = self._f[rows]
        if self._in_idx.size:
            kb = self._k_b_rows[layer]
            self._matvec_add(kb, np.ascontiguousarray(self._presc_vals[self._in_off :]), f)
        if self.f_ext is not None:
            np.subtract(f, self.f_ext[rows], out=f)
        a = f * self._neg_inv_m[rows]
        v = self._tr.v[rows] + a * hdt  # v_{n+1}
        vh = a * hdt + v  # v_{n+3/2}
        return vh * dt + self._tr.u[rows]  # u_{n+2}

    def get_interface(self, layer: str) -> np.ndarray:
        if not self._trial:
            raise CallOrderError(f"{self.name}: get_interface({layer!r}) needs a trial step: call step() first")
        nodes = self._layer_nodes.get(layer)
        if nodes is None:
            raise KeyError(f"{self.name}: unknown layer {layer!r}; valid layers: {sorted(self._layer_nodes)}")
        return self._tr.u[nodes]

    def commit(self) -> None:
        if not self._trial:
            raise CallOrderError(f"{self.name}: commit() without a trial step: call step() first")
        self._c, self._tr = self._tr, self._c
        self.step_index += 1
        self.t = self.step_index * self.dt
        self._trial = False
        self._record()

    def rollback(self) -> None:
        self._trial = False
        # input layers fall back to the committed values unless set again
        if self._presc_idx.size:
            self._presc_vals[:] = self._c.u[self._presc_idx]

    # -- checkpoints: several committed steps can be undone (a time window of a subcycled coupling)
    def save_checkpoint(self) -> None:
        """Remember the committed state (call with no trial pending)."""
        if self._trial:
            raise CallOrderError(f"{self.name}: save_checkpoint() with a trial pending: commit() or rollback() first")
        c = self._c
        self._checkpoint = (c.u.copy(), c.v.copy(), c.a.copy(), c.strain, self.step_index, self.t, len(self.history), self._presc_vals.copy())

    def restore_checkpoint(self) -> None:
        """Return to the state of the last :meth:`save_checkpoint`, forgetting the steps since (history too)."""
        cp = getattr(self, "_checkpoint", None)
        if cp is None:
            raise CallOrderError(f"{self.name}: restore_checkpoint() needs save_checkpoint() first")
        u, v, a, strain, step, t, rows, presc = cp
        c = self._c
        c.u[:], c.v[:], c.a[:], c.strain = u, v, a, strain
        self.step_index, self.t = step, t
        self.history.truncate(rows)
        self._presc_vals[:] = presc
        self._trial = False
        self._phase = 0

    def _record(self) -> None:
        c = self._c
        kin = 0.5 * float(np.dot(self.mass, c.v * c.v))
        self.history.append(self.step_index, self.t, c.u[self.probes], kin, c.strain)

    def fields(self) -> dict[str, np.ndarray]:
        c = self._c
        return {"x": self.x.copy(), "u": c.u.copy(), "v": c.v.copy(), "a": c.a.copy()}

    def probe_history(self, first_row: int = 0) -> dict[str, np.ndarray]:
        return self.history.since(first_row)

    def energies(self) -> dict[str, float]:
        c = self._c
        kin = 0.5 * float(np.dot(self.mass, c.v * c.v))
        return {"kinetic": kin, "strain": c.strain, "total": kin + c.strain}

    # -- helpers for runners ----------------------------------------------------------------
    @property
    def u(self) -> np.ndarray:
        """Committed displacement (m), read-only view."""
        v = self._c.u.view()
        v.flags.writeable = False
        return v
