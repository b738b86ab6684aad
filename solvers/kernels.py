"""Optional compiled kernels (numba) for :class:`~pdfe.solvers.central_difference.CentralDifferenceSolver`,
bitwise the numpy step.

The numpy step of a PD bar (5,004 dofs, 7 nonzeros a row) spends most of its ~40 us in a dozen
numpy and scipy calls of 1-2 us each and in the Python between them, not in arithmetic. A
:class:`CompiledKernel` does the same step in two compiled calls (predict, drive, K_A u, input
layers, K_B u_in; then f_ext, a_{n+1}, v_{n+1} and the prescribed velocities), with the strain
energy's dot product left to numpy between them, and the split phases (``predict`` /
``interior`` / ``correct``, used by the direct data path) as one or two compiled calls each.

**Bitwise equality with the numpy step** (tested, ``tests/unit/test_kernels.py``): every value of
the state (u, v, a, f) is computed with the same IEEE operations in the same order as numpy:

* elementwise operations (``np.multiply(c.a, dt/2, out=v); v += c.v`` ...) round once per element
  whatever SIMD width numpy uses, and the compiled loop does the same roundings in the same
  order (numba without ``fastmath`` neither reassociates nor contracts a*b+c into an FMA);
* the mat-vec reproduces scipy's ``csr_matvec``: per row ``sum = y[i]``, then ``sum += A[jj] *
  x[col]`` over the row's stored entries in index order. scipy's x86-64 wheels are built for the
  baseline ISA (no FMA), so each product is rounded before the add, as here. Where scipy was
  built with FMA contraction (possible on aarch64) the two may differ in the last bit: every
  solver checks the compiled mat-vecs against scipy's on a random vector before it uses them,
  and keeps the numpy step when they differ (logged);
* K_A's interior rows are summed from a (2b+1, n) band (b = 3 for PD with delta = 3.015 dx, 1 for
  FE bars; :func:`band_of`), each row in column order: the band's extra zeros add exact zeros to
  a sum started at +0.0, which is never -0.0, so no bit changes (finite values); edge rows, other
  bandwidths and K_B stay CSR;
* the energies stay numpy calls (``np.dot`` is BLAS, whose summation order a compiled loop does
  not reproduce), so they are bitwise too.

**When it is used** (:func:`policy`, env ``PDFE_KERNELS``): ``numpy`` never; ``numba`` at once
(numba imported and the kernels loaded at the solver's construction: benchmarks, tests);
``auto`` (default) when numba is importable and the run is long: once a solver has been stepping
for :data:`AUTO_AFTER_S` seconds, the kernels are loaded in a background thread while the numpy
step goes on, and the solver switches at a step boundary once they are ready and its check
passed (both steps are bitwise equal, so where the switch falls changes no result). Loading
costs about a second of CPU and 100 MB of memory (numba and LLVM; a first compilation takes
seconds more, then numba's disk cache serves it): paid only by runs that have already lasted as
long, i.e. at most twice the best choice made in hindsight. So numba is never imported by
``import pdfe.solvers...`` nor by a short run, and never delays a solver's start-up.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import threading

import numpy as np

log = logging.getLogger("pdfe.kernels")

#: policy 'auto': seconds a solver steps with numpy before the kernels are loaded (about their load time)
AUTO_AFTER_S = 1.0

_KERNELS: dict | None = None
_FAILED: str | None = None
_LOCK = threading.Lock()  # held while loading
_START = threading.Lock()  # held while starting the loader thread
_THREAD: threading.Thread | None = None


def policy() -> str:
    """'numpy', 'numba' or 'auto', from ``PDFE_KERNELS`` (default 'auto'; 'auto' without numba installed is 'numpy')."""
    want = os.environ.get("PDFE_KERNELS", "auto").strip().lower() or "auto"
    if want not in ("numpy", "numba", "auto"):
        raise ValueError(f"PDFE_KERNELS={want!r} is not valid; valid: numpy, numba, auto")
    if want == "auto" and importlib.util.find_spec("numba") is None:
        return "numpy"
    return want


def kernels() -> dict | None:
    """The compiled kernels if loaded (import numba, compile or read numba's cache), else None. Blocks while loading."""
    global _KERNELS, _FAILED
    with _LOCK:
        if _KERNELS is None and _FAILED is None:
            try:
                _KERNELS = _build()
            except Exception as err:  # noqa: BLE001 - no numba, or it cannot compile here: numpy it is
                _FAILED = f"{type(err).__name__}: {err}"
                log.warning("compiled kernels unavailable, the numpy step is used: %s", _FAILED)
        return _KERNELS


def ready() -> dict | None:
    """The kernels if they are loaded already (never blocks)."""
    return _KERNELS


def failed() -> bool:
    """True when loading the kernels failed in this process."""
    return _FAILED is not None


def load_in_background() -> None:
    """Start loading the kernels in a daemon thread (once per process)."""
    global _THREAD
    if _THREAD is not None:
        return
    with _START:
        if _THREAD is None and _KERNELS is None and _FAILED is None:
            _THREAD = threading.Thread(target=kernels, name="pdfe-kernels", daemon=True)
            _THREAD.start()


def _build() -> dict:
    """Compile (or load from numba's on-disk cache) the kernels."""
    from numba import njit
    from numba import uint64 as U  # unsigned loop indices: no negative-index wrap-around test per access

    jit = njit(cache=True, fastmath=False, boundscheck=False, nogil=True)

    @jit
    def predict(c_u, c_v, c_a, t_u, t_v, hdt, dt):
        """t_v = c_a * (dt/2) + c_v (m/s); t_u = t_v * dt + c_u (m): numpy's roundings."""
        for i in range(U(c_u.size)):
            vh = c_a[i] * hdt + c_v[i]
            t_v[i] = vh
            t_u[i] = vh * dt + c_u[i]

    @jit
    def csr_rows(a_ptr, a_idx, a_dat, x, f, r0, r1):
        """f[i] = (A x)[i] for rows r0..r1-1 of a CSR matrix, summed from +0.0 in scipy's order."""
        for i in range(U(r0), U(r1)):
            s = 0.0
            for jj in range(a_ptr[i], a_ptr[i + U(1)]):
                s += a_dat[jj] * x[a_idx[jj]]
            f[i] = s

    @jit
    def band7(band, x, f):
        """f[i] = sum over m = 0..6 of band[m, i] x[i - 3 + m] for rows 3..n-4, in column order."""
        n = U(x.size)
        for i in range(U(3), n - U(3)):
            s = 0.0
            for m in range(U(7)):
                s += band[m, i] * x[i - U(3) + m]
            f[i] = s

    @jit
    def band3(band, x, f):
        """f[i] = sum over m = 0..2 of band[m, i] x[i - 1 + m] for rows 1..n-2, in column order."""
        n = U(x.size)
        for i in range(U(1), n - U(1)):
            s = 0.0
            for m in range(U(3)):
                s += band[m, i] * x[i - U(1) + m]
            f[i] = s

    @jit
    def interior(a_ptr, a_idx, a_dat, band, b, t_u, f):
        """f = K_A t_u (N): rows b..n-b-1 from the band (b = 3 or 1), the b edge rows on each side
        (every row when b < 0) from the CSR arrays."""
        n = t_u.size
        if b == 3:
            band7(band, t_u, f)
        elif b == 1:
            band3(band, t_u, f)
        lo, hi = (b, n - b) if b > 0 else (n, n)
        csr_rows(a_ptr, a_idx, a_dat, t_u, f, 0, lo)
        csr_rows(a_ptr, a_idx, a_dat, t_u, f, hi, n)

    @jit
    def inputs(t_u, f, b_ptr, b_idx, b_dat, b_rows, in_idx, presc_vals, in_off, xin):
        """Input-layer data into t_u (m), then f += K_B u_in (N), scipy's order, rows ``b_rows`` only
        (the others hold no entry: their sums are f[i] unchanged)."""
        n_in = in_idx.size
        for j in range(n_in):  # signed: in_off + j stays an integer index
            v = presc_vals[in_off + j]
            t_u[in_idx[j]] = v
            xin[j] = v
        for r in range(U(b_rows.size)):
            i = b_rows[r]
            s = f[i]
            for jj in range(b_ptr[i], b_ptr[i + U(1)]):
                s += b_dat[jj] * xin[b_idx[jj]]
            f[i] = s

    @jit
    def interior_inputs(a_ptr, a_idx, a_dat, band, b, t_u, f, b_ptr, b_idx, b_dat, b_rows, in_idx, presc_vals, in_off, xin):
        """f = K_A t_u, then the input-layer data into t_u and f += K_B u_in (one call for a whole step)."""
        interior(a_ptr, a_idx, a_dat, band, b, t_u, f)
        inputs(t_u, f, b_ptr, b_idx, b_dat, b_rows, in_idx, presc_vals, in_off, xin)

    @jit
    def finish(c_u, t_u, t_v, t_a, f, nim, f_ext, has_ext, hdt, dt, presc_idx):
        """f -= f_ext; a = f * (-1/m) (m/s^2); v += a * (dt/2) (m/s); prescribed v = (u - u_n) / dt."""
        if has_ext:
            for i in range(U(f.size)):
                f[i] = f[i] - f_ext[i]
        for i in range(U(f.size)):
            a = f[i] * nim[i]
            t_a[i] = a
            t_v[i] = t_v[i] + a * hdt
        for j in range(U(presc_idx.size)):
            p = presc_idx[j]
            t_v[p] = (t_u[p] - c_u[p]) / dt

    @jit
    def early(rows, f, r_ptr, r_idx, r_dat, presc_vals, in_off, f_ext, has_ext, nim, t_v, t_u, hdt, dt, out):
        """u_{n+2} (m) of an output layer's dofs ``rows`` from f = K_A u_{n+1} there, the K_B rows of
        the layer (CSR, columns index the input values presc_vals[in_off:]) and the trial v, u:
        the arithmetic of CentralDifferenceSolver.early_output, row by row in the same order."""
        for r in range(U(rows.size)):
            i = rows[r]
            s = f[i]
            for jj in range(r_ptr[r], r_ptr[r + U(1)]):
                s += r_dat[jj] * presc_vals[in_off + r_idx[jj]]
            if has_ext:
                s = s - f_ext[i]
            a = s * nim[i]
            v = t_v[i] + a * hdt
            vh = a * hdt + v
            out[r] = vh * dt + t_u[i]

    out = {"predict": predict, "interior": interior, "inputs": inputs, "interior_inputs": interior_inputs,
           "finish": finish, "csr_rows": csr_rows, "early": early}
    _warm_up(out)
    return out


def _warm_up(k: dict) -> None:
    """Call every kernel once on a tiny problem with the argument types a solver passes, so that
    numba compiles (or loads from its cache) all of them here, not inside a step."""
    n, f8, u8 = 8, np.float64, np.uint64
    x = [np.zeros(n, dtype=f8) for _ in range(8)]
    ptr, idx, dat = np.arange(n + 1, dtype=u8), np.arange(n, dtype=u8), np.ones(n)
    rows, in_idx, presc = np.arange(n, dtype=u8), np.arange(2, dtype=u8), np.zeros(3)
    band = np.zeros((7, n))
    k["predict"](x[0], x[1], x[2], x[3], x[4], 0.5, 1.0)
    for b in (3, 1, -1):
        k["interior"](ptr, idx, dat, band[: 2 * max(b, 0) + 1] if b > 0 else np.zeros((1, 1)), b, x[3], x[5])
        k["interior_inputs"](ptr, idx, dat, band[: 2 * max(b, 0) + 1] if b > 0 else np.zeros((1, 1)), b, x[3], x[5],
                             ptr[:3], idx[:2] % 2, dat[:2], rows[:2], in_idx, presc, 1, np.zeros(2))
    k["inputs"](x[3], x[5], ptr[:3], idx[:2] % 2, dat[:2], rows[:2], in_idx, presc, 1, np.zeros(2))
    for has_ext in (False, True):
        k["finish"](x[0], x[3], x[4], x[6], x[5], x[7], x[1], has_ext, 0.5, 1.0, rows[:1])
        k["early"](rows[:2], x[5], ptr[:3], idx[:2] % 2, dat[:2], presc, 1, x[1], has_ext, x[7], x[4], x[3], 0.5, 1.0, np.zeros(2))


def band_of(k) -> tuple[np.ndarray, int]:
    """(band, b): the diagonals -b..b of the square sparse matrix ``k`` as rows of a (2b+1, n)
    array (``band[m, i] = k[i, i - b + m]``, zeros where k stores nothing) for b = 1 or 3 (FE
    bars, PD with delta = 3.015 dx); else an empty (1, 1) band and b = -1 (every row from CSR)."""
    n = k.shape[0]
    coo = k.tocoo()
    half = int(np.max(np.abs(coo.col.astype(np.int64) - coo.row))) if coo.nnz else 0
    b = {0: 1, 1: 1, 2: 3, 3: 3}.get(half, -1)
    if b < 0 or n <= 2 * b:
        return np.zeros((1, 1)), -1
    band = np.zeros((2 * b + 1, n))
    band[coo.col - coo.row + b, coo.row] = coo.data
    return band, b


class CompiledKernel:
    """The step phases of one :class:`~pdfe.solvers.central_difference.CentralDifferenceSolver`
    as compiled calls on its own arrays (the state ``_c`` / ``_tr`` is read at every call: commit
    swaps it). Construct with :meth:`attach`, which checks the compiled mat-vecs against scipy's."""

    def __init__(self, solver, k: dict):
        self.s, self.k = solver, k
        u64 = np.uint64
        ka, kb = solver._k_a, solver._k_b
        self.ka = (ka.indptr.astype(u64), ka.indices.astype(u64), np.ascontiguousarray(ka.data))
        self.band, self.b = band_of(ka)
        self.kb = (kb.indptr.astype(u64), kb.indices.astype(u64), np.ascontiguousarray(kb.data),
                   np.flatnonzero(np.diff(kb.indptr)).astype(u64))
        self.in_idx = np.ascontiguousarray(solver._in_idx, dtype=u64)
        self.presc_idx = np.ascontiguousarray(solver._presc_idx, dtype=u64)
        self.drive_idx = np.ascontiguousarray(solver._drive_idx, dtype=u64)
        self.in_off = int(solver._in_off)
        self.xin = np.zeros(self.in_idx.size)
        self._no_ext = np.zeros(1)
        self.dt = float(solver.dt)
        self.hdt = 0.5 * self.dt
        #: per displacement output layer: (its dofs, K_B rows as CSR arrays, output buffer) for early_output
        self.early_layers = {}
        for ln, kbr in solver._k_b_rows.items():
            rows = np.ascontiguousarray(solver._layer_dofs[ln], dtype=u64)
            self.early_layers[ln] = (rows, kbr.indptr.astype(u64), kbr.indices.astype(u64), np.ascontiguousarray(kbr.data),
                                     np.empty(rows.size))

    @classmethod
    def attach(cls, solver, k: dict) -> CompiledKernel | None:
        """A kernel for ``solver``, or None (logged) when its mat-vecs are not bitwise scipy's here."""
        from pdfe.solvers.lumped import matvec_add

        kern = cls(solver, k)
        rng = np.random.default_rng(12345)
        n = solver.mass.size
        x = rng.standard_normal(n) * np.exp(rng.uniform(-30, 30, n))
        want, got = np.zeros(n), np.zeros(n)
        matvec_add(solver._k_a, x, want)
        k["interior"](*kern.ka, kern.band, kern.b, x, got)
        ok = want.tobytes() == got.tobytes()
        if solver._in_idx.size:
            f0 = rng.standard_normal(n)
            xin = rng.standard_normal(solver._in_idx.size)
            want = f0.copy()
            matvec_add(solver._k_b, xin, want)
            got, u = f0.copy(), np.zeros(n)
            vals = np.concatenate([np.zeros(kern.in_off), xin])
            k["inputs"](u, got, *kern.kb, kern.in_idx, vals, kern.in_off, kern.xin)
            ok = ok and want.tobytes() == got.tobytes()
        if not ok:
            log.warning("%s: the compiled mat-vec differs from scipy's in the last bit on this machine "
                        "(an FMA-contracting build?): keeping the numpy step", solver.name)
            return None
        return kern

    def predict(self) -> None:
        """Trial u (m), v (m/s) at t_{n+1} of every dof from the committed state (the solver then
        applies its drive, as the numpy step does)."""
        c, tr = self.s._c, self.s._tr
        self.k["predict"](c.u, c.v, c.a, tr.u, tr.v, self.hdt, self.dt)

    def interior(self) -> None:
        """f = K_A u_{n+1} (N)."""
        self.k["interior"](*self.ka, self.band, self.b, self.s._tr.u, self.s._f)

    def inputs(self) -> None:
        """Input-layer data into u_{n+1} (m), f += K_B u_in (N)."""
        s = self.s
        if self.in_idx.size:
            self.k["inputs"](s._tr.u, s._f, *self.kb, self.in_idx, s._presc_vals, self.in_off, self.xin)

    def interior_inputs(self) -> None:
        """:meth:`interior` and :meth:`inputs` in one compiled call."""
        s = self.s
        self.k["interior_inputs"](*self.ka, self.band, self.b, s._tr.u, s._f, *self.kb, self.in_idx, s._presc_vals, self.in_off, self.xin)

    def early(self, layer: str) -> np.ndarray:
        """u_{n+2} (m, a new ``[n_layer, dim]`` array) of a displacement output layer, bitwise
        CentralDifferenceSolver.early_output's numpy arithmetic (call after set_interface)."""
        s = self.s
        rows, ptr, idx, dat, buf = self.early_layers[layer]
        tr, f_ext = s._tr, s.f_ext
        self.k["early"](rows, s._f, ptr, idx, dat, s._presc_vals, self.in_off, self._no_ext if f_ext is None else f_ext,
                        f_ext is not None, s._neg_inv_m, tr.v, tr.u, self.hdt, self.dt, buf)
        return buf.reshape(-1, s.dim).copy()

    def finish(self) -> None:
        """f -= f_ext, a_{n+1} (m/s^2), v_{n+1} (m/s), prescribed velocities (u_{n+1} - u_n) / dt."""
        s = self.s
        tr, f_ext = s._tr, s.f_ext  # read at every call: a time-dependent load updates f_ext in place
        self.k["finish"](s._c.u, tr.u, tr.v, tr.a, s._f, s._neg_inv_m, self._no_ext if f_ext is None else f_ext,
                         f_ext is not None, self.hdt, self.dt, self.presc_idx)
