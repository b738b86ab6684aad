"""Plate experiments that are not product: the plain Dirichlet junction, the graded zone's
partitioned run in one process, and SPEC's ``plate_wave`` as hard-coded numerics.

Layout as in ``solvers.plate.pd``: nodes [n, 2] (m), interleaved dofs, SI units. Used by
tests/solvers/couplings/test_plate_junction.py, tests/coupling_manager/test_plate_wave.py and bench/plate_study.py
(the tables of docs/plate.md sections 4-5).

Plain junction (``build_plain_junction``): FE owns x < x_I, PD owns x >= x_I. PD's Gamma_1 are
the n1 = floor(m + 1/2) PD columns left of x_I (every PD bond of a PD-owned node ends on a PD
node or on Gamma_1), driven by the FE field through the FE shape functions at the PD points; FE's
Gamma_2 is the FE column at x = x_I, driven by the PD field through bilinear interpolation on the
PD grid. With lumped mass and central differences the converged Schwarz step is the explicit step
of u'' = -A_eff u on [FE free dofs, PD free dofs] (``plain_effective_operator``; SPEC "Schwarz
with free overlap"): a non-real eigenvalue lambda grows at |Im sqrt(lambda)| (1/s) for every dt
(:mod:`pdfe.reproduction.schwarz_spectra`). On matching grids its runs are the case's
``schwarz.junction = "dirichlet"`` (configurations 3-5) to round-off; on non-matching grids the
product's Dirichlet bands differ from it.

Partitioned zone (``PartitionedZoneRun``): the two sides of
:func:`pdfe.solvers.couplings.plate_junction.zone_sides` stepped in one loop, exchanging their
partial interface forces: the scheme the Schwarz graded junction runs between two solvers.

``PlateWave`` and the functions after it: SPEC case ``plate_wave`` without the framework.
Plate [0, 0.2] x [0, 0.1] m, periodic in y (period 0.1 m), x = 0 fixed, FE left of x_I = 0.1 m,
PD right of it. Drive u_x(t) = A exp(-((t - t0) / tau)^2) (m), A = 1e-5 m, tau = 2e-5 s,
t0 = 8e-5 s, u_y free, on the PD nodes within delta of x = 0.2 m (FE reference: the edge nodes).
R = max over PD nodes with x > x_I + delta of |u_c - u_PD,ref| (m, Euclidean) at 4.9e-4 s, the
reference being full PD on the same grid. T = the same over FE-grid nodes with x < x_I - delta
against the full-FE reference. Every run uses :class:`CentralDifferenceSolver` with the drive as an
input layer. dt = 1e-6 s. The case itself runs through ``pdfe.run`` (``cases/plate_wave.toml``);
this copy adds the plain junction and zone variants the case does not offer.

Helpers of the same tests and bench: ``dof_coordinates`` (the 1D ``x`` these stand-alone runs give
the integrator), ``plate_solver`` (one explicit solver over a plate model), ``bump_start`` (the small plate's
start), ``random_start_norms`` (the plain run's growth in the time domain), ``modified_energy`` (the exact
discrete invariant of velocity Verlet) and ``gershgorin_time_step`` (a lower bound of the critical step, against the
eigen-solve the solvers use).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pdfe.reproduction.schwarz_spectra import growth_rate
from pdfe.solvers.couplings.plate_junction import ZoneJunction, build_zone_junction, zone_sides
from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver
from pdfe.solvers.matching import match_nodes
from pdfe.solvers.plate.fe import FEPlate, build_fe_plate
from pdfe.solvers.plate.pd import PDPlate, build_pd_plate, dofs_of


def _tol(dx: float) -> float:
    return 1e-9 * dx


def dof_coordinates(x: np.ndarray) -> np.ndarray:
    """A 1D stand-in for the integrator's ``x`` (it takes one coordinate per dof today): the node's
    x-coordinate repeated for each component (m), shape [n * dim]."""
    return np.repeat(np.asarray(x, dtype=float)[:, 0], x.shape[1])


def grid_interpolation(
    x0: float, dx: float, ncols: int, ny: int, points: np.ndarray, period_y: float | None = None
) -> sp.csr_matrix:
    """Bilinear interpolation (-) on a square grid (node = col * ny + row at (x0 + col dx, row dx)).

    Returns the interleaved [n_pts * 2, ncols * ny * 2] matrix with u(points) = S @ u_grid.
    Points on grid nodes get weight 1 on that node exactly. ``period_y``: rows wrap.
    """
    pts = np.asarray(points, dtype=float)
    s = (pts[:, 0] - x0) / dx
    r = pts[:, 1] / dx
    c0 = np.clip(np.floor(s + 1e-9), 0, ncols - 2).astype(np.int64)
    fx = np.clip(s - c0, 0.0, 1.0)
    if period_y is not None:
        rf = np.floor(r + 1e-9)
        fy = np.clip(r - rf, 0.0, 1.0)
        r0 = rf.astype(np.int64) % ny
        r1 = (r0 + 1) % ny
    else:
        r0 = np.clip(np.floor(r + 1e-9), 0, ny - 2).astype(np.int64)
        fy = np.clip(r - r0, 0.0, 1.0)
        r1 = r0 + 1
    fx = np.where(fx < 1e-9, 0.0, np.where(fx > 1 - 1e-9, 1.0, fx))
    fy = np.where(fy < 1e-9, 0.0, np.where(fy > 1 - 1e-9, 1.0, fy))
    n = pts.shape[0]
    rows = np.tile(np.arange(n), 4)
    cols = np.concatenate([c0 * ny + r0, (c0 + 1) * ny + r0, c0 * ny + r1, (c0 + 1) * ny + r1])
    vals = np.concatenate([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
    S = sp.csr_matrix((vals, (rows, cols)), shape=(n, ncols * ny))
    S.eliminate_zeros()
    return sp.csr_matrix(sp.kron(S, sp.identity(2), format="csr"))


def bump_start(x: np.ndarray) -> np.ndarray:
    """The small plate's bump start (m, flat interleaved): u_x = 1e-6 exp(-r^2 / (3 mm)^2) about (0.03, 0.01) m,
    u_y = 0; on the PD side of the 0.04 x 0.02 m junctions it sends waves at every angle to the interface."""
    r2 = (x[:, 0] - 0.03) ** 2 + (x[:, 1] - 0.01) ** 2
    return np.column_stack([1e-6 * np.exp(-r2 / 0.003**2), 0 * x[:, 0]]).ravel()


def plate_solver(
    model,
    dt: float,
    *,
    kind: str = "pd",
    name: str = "zone",
    u0=None,
    layers: dict | None = None,
    drive_dofs: np.ndarray | None = None,
    dt_critical: float | None = math.inf,
) -> CentralDifferenceSolver:
    """One :class:`CentralDifferenceSolver` over a whole plate model (anything with ``x`` [n, 2] (m), ``mass``
    (kg per dof), ``stiffness`` (N/m) and ``fixed_dofs``: an FE or PD plate, a zone junction) at step ``dt`` (s).
    ``u0``: the start (m, flat; rest if None); ``layers``: the solver's layers, ``drive_dofs`` one more input
    layer ``"drive"`` after them. ``dt_critical``: inf (the default) skips the critical-step check (the studies
    choose dt), None computes it."""
    layers = dict(layers or {})
    if drive_dofs is not None:
        layers["drive"] = ("input", np.asarray(drive_dofs))
    return CentralDifferenceSolver(
        kind=kind,
        name=name,
        x=dof_coordinates(model.x),
        mass=model.mass,
        stiffness=model.stiffness,
        dt=dt,
        fixed=model.fixed_dofs,
        layers=layers,
        u0=u0,
        dt_critical=dt_critical,
    )


# ----------------------------------------------------------------------------------------------
# plain Dirichlet-Dirichlet junction
# ----------------------------------------------------------------------------------------------
@dataclass
class PlainJunction:
    """The two Schwarz subdomains of the plain junction and the maps between their layers.

    ``fe``: FE plate on [0, x_I] (column x_I = Gamma_2, x = 0 fixed); ``pd``: PD plate on
    [x_I - n1 dx, Lx] (columns left of x_I = Gamma_1). ``W`` [|Gamma_2 dofs|, PD dofs] maps PD
    displacements to Gamma_2, ``N`` [|Gamma_1 dofs|, FE dofs] FE displacements (Gamma_2 included)
    to Gamma_1.
    """

    fe: FEPlate
    pd: PDPlate
    x_I: float
    fe_in: np.ndarray  # Gamma_2 dofs (FE)
    pd_in: np.ndarray  # Gamma_1 dofs (PD)
    W: sp.csr_matrix
    N: sp.csr_matrix

    @property
    def fe_free(self) -> np.ndarray:
        f = np.ones(self.fe.mass.size, bool)
        f[self.fe.fixed_dofs] = False
        f[self.fe_in] = False
        return f

    @property
    def pd_free(self) -> np.ndarray:
        f = np.ones(self.pd.mass.size, bool)
        f[self.pd.fixed_dofs] = False
        f[self.pd_in] = False
        return f


def build_plain_junction(
    Lx: float = 0.04,
    Ly: float = 0.02,
    x_I: float = 0.02,
    dx_pd: float = 1e-3,
    dx_fe: float = 1e-3,
    E: float = 1e9,
    rho: float = 7800.0,
    h: float = 1e-3,
    m: float = 3.015,
    periodic_y: bool = False,
    n_gamma1: int | None = None,
    calibration: str | None = None,
) -> PlainJunction:
    """Plain junction on [0, Lx] x [0, Ly] (m): FE (x = 0 fixed) on x < x_I, PD on x >= x_I."""
    n1 = int(math.floor(m + 0.5)) if n_gamma1 is None else int(n_gamma1)
    fe = build_fe_plate(x_I, Ly, dx_fe, E, rho, h, periodic_y=periodic_y, fix_x0=True)
    x0 = x_I - n1 * dx_pd
    pd = build_pd_plate(Lx - x0, Ly, dx_pd, E, rho, h, m, periodic_y=periodic_y, x0=x0, calibration=calibration)
    t = _tol(dx_pd)
    fe_in_nodes = np.flatnonzero(fe.x[:, 0] > x_I - t)
    pd_in_nodes = np.flatnonzero(pd.x[:, 0] < x_I - t)
    ny = int(round(Ly / dx_pd)) + (0 if periodic_y else 1)
    ncols = pd.x.shape[0] // ny
    W = grid_interpolation(x0, dx_pd, ncols, ny, fe.x[fe_in_nodes], Ly if periodic_y else None)
    N = fe.interpolation(pd.x[pd_in_nodes])
    j = PlainJunction(fe, pd, x_I, dofs_of(fe_in_nodes), dofs_of(pd_in_nodes), W, N)
    if np.any(~j.pd_free[np.unique(W.indices)]):
        raise ValueError("PD -> FE interpolation reaches a Gamma_1 node")
    return j


def plain_effective_operator(j: PlainJunction) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense A_eff (1/s^2) of the converged plain junction on z = [FE free dofs, PD free dofs].

    FE rows: M_F^-1 (K_FF u_F + K_F2 W u_P); PD rows: M_P^-1 (K_PP u_P + K_P1 (N_F u_F + N_2 W u_P)),
    Gamma_2 values being PD's (explicit: the free nodes' trial values), Gamma_1 FE's with its
    Gamma_2 column. Returns (A, FE free dof indices, PD free dof indices).
    """
    F, P = np.flatnonzero(j.fe_free), np.flatnonzero(j.pd_free)
    kf, kp = j.fe.stiffness.tocsr(), j.pd.stiffness.tocsr()
    W = j.W.tocsc()[:, P].toarray()  # Gamma_2 from PD free dofs
    NF = j.N.tocsc()[:, F].toarray()
    N2 = j.N.tocsc()[:, j.fe_in].toarray()
    nF, nP = F.size, P.size
    A = np.zeros((nF + nP, nF + nP))
    A[:nF, :nF] = kf[F][:, F].toarray()
    A[:nF, nF:] = kf[F][:, j.fe_in].toarray() @ W
    kp1 = kp[P][:, j.pd_in].toarray()
    A[nF:, :nF] = kp1 @ NF
    A[nF:, nF:] = kp[P][:, P].toarray() + kp1 @ (N2 @ W)
    A[:nF] /= j.fe.mass[F, None]
    A[nF:] /= j.pd.mass[P, None]
    return A, F, P


def transverse_growth_rates(j: PlainJunction) -> tuple[np.ndarray, np.ndarray]:
    """Growth rate (1/s) of the plain junction per transverse wavenumber k_y (1/m).

    For a junction periodic in y on matching grids (every column alike), A_eff commutes with the
    shift by dx in y, so it is block-diagonal in the Fourier modes exp(i k_y y), k_y = 2 pi n / Ly:
    each block acts on one complex amplitude per (side, column, component). Returns (k_y, growth).
    n = 0 (u independent of y) is the 1D limit.
    """
    if j.fe.periodic_y is None or abs(j.fe.dx - j.pd.dx) > _tol(j.pd.dx):
        raise ValueError("transverse blocks need a junction periodic in y with matching grids")
    A, F, P = plain_effective_operator(j)
    X = np.vstack([j.fe.x[F // 2], j.pd.x[P // 2]])
    comp = np.concatenate([F % 2, P % 2])
    side = np.concatenate([np.zeros(F.size, int), np.ones(P.size, int)])
    key = np.rint(X[:, 0] / _tol(1.0)).astype(np.int64) * 4 + comp * 2 + side
    uk, inv = np.unique(key, return_inverse=True)
    Ly = j.fe.periodic_y
    ny = int(round(Ly / j.pd.dx))
    ks, gs = [], []
    for n in range(ny // 2 + 1):
        ky = 2 * np.pi * n / Ly
        Q = np.zeros((X.shape[0], uk.size), complex)
        Q[np.arange(X.shape[0]), inv] = np.exp(1j * ky * X[:, 1]) / math.sqrt(ny)
        ks.append(ky)
        gs.append(growth_rate(np.linalg.eigvals(Q.conj().T @ A @ Q)))
    return np.array(ks), np.array(gs)


class PlainSchwarzRun:
    """The converged plain junction in the time domain: two :class:`CentralDifferenceSolver` s
    exchanging their layers every step (Jacobi; with lumped mass the first exchange is the fixed
    point, SPEC), as the Schwarz manager's direct path does.

    Per step: both ``predict`` (free dofs at t_{n+1}); Gamma_2 = W u_PD; Gamma_1 = N [u_FE free,
    Gamma_2]; both ``set_interface``, ``interior``, ``correct``, ``commit``. ``drive``: optional
    (dofs of the PD plate, function t -> values (m)) prescribed as one more input layer.
    """

    def __init__(
        self,
        j: PlainJunction,
        dt: float,
        u0_fe=None,
        u0_pd=None,
        drive: tuple[np.ndarray, Callable] | None = None,
        dt_critical: float | None = None,
    ):
        self.j = j
        fe, pd = j.fe, j.pd
        self.W_out = np.unique(j.W.indices)
        self.W = sp.csr_matrix(j.W.tocsc()[:, self.W_out])
        Nc = j.N.tocsc()
        n_out = np.setdiff1d(np.unique(j.N.indices), j.fe_in)
        self.N_out = n_out
        self.NF = sp.csr_matrix(Nc[:, n_out])
        self.N2 = sp.csr_matrix(Nc[:, j.fe_in])
        fe_layers = {"g2": ("input", j.fe_in), "out": ("output", n_out)}
        self.fe = plate_solver(fe, dt, kind="fe", name="fe", u0=u0_fe, layers=fe_layers, dt_critical=dt_critical)
        self.drive = drive
        self.pd = plate_solver(
            pd,
            dt,
            kind="pd",
            name="pd",
            u0=u0_pd,
            layers={"g1": ("input", j.pd_in), "out": ("output", self.W_out)},
            drive_dofs=None if drive is None else drive[0],
            dt_critical=dt_critical,
        )
        self.dt = dt
        self.steps = 0

    def step(self) -> None:
        fe, pd = self.fe, self.pd
        fe.predict()
        pd.predict()
        g2 = self.W @ pd.trial_values("out")
        g1 = self.NF @ fe.trial_values("out") + self.N2 @ g2
        fe.set_interface("g2", g2)
        pd.set_interface("g1", g1)
        if self.drive is not None:
            pd.set_interface("drive", self.drive[1]((self.steps + 1) * self.dt))
        fe.interior()
        fe.correct()
        pd.interior()
        pd.correct()
        fe.commit()
        pd.commit()
        self.steps += 1

    def energy(self) -> float:
        """Sum of both sides' energies (J), each with its input layers (the README's Schwarz convention)."""
        return self.fe.energies()["total"] + self.pd.energies()["total"]

    def norm(self) -> float:
        """sqrt(u.M u + dt^2 v.M v) over the free dofs of both sides (kg^1/2 m): grows like exp(g t)
        for a growing mode."""
        s = 0.0
        for solver, free in ((self.fe, self.j.fe_free), (self.pd, self.j.pd_free)):
            f = {k: v.reshape(-1) for k, v in solver.fields().items()}  # per dof
            s += float(np.sum(solver.mass[free] * (f["u"][free] ** 2 + (self.dt * f["v"][free]) ** 2)))
        return math.sqrt(s)


def random_start_norms(j: PlainJunction, dt: float, steps: int, every: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The plain junction's Schwarz run from a random start (1e-9 m normal, seed 0, FE then PD): times t (s) and
    ln of :meth:`PlainSchwarzRun.norm` every ``every`` steps over ``steps`` steps; the slope of a log-linear fit
    over a window is the time-domain growth rate (1/s)."""
    rng = np.random.default_rng(0)
    r = PlainSchwarzRun(
        j,
        dt,
        u0_fe=1e-9 * rng.standard_normal(j.fe.mass.size),
        u0_pd=1e-9 * rng.standard_normal(j.pd.mass.size),
        dt_critical=math.inf,
    )
    ts, ln = [], []
    for n in range(steps):
        r.step()
        if n % every == 0:
            ts.append(r.steps * dt)
            ln.append(math.log(r.norm()))
    return np.array(ts), np.array(ln)


# ----------------------------------------------------------------------------------------------
# the graded zone, partitioned, in one loop
# ----------------------------------------------------------------------------------------------
class PartitionedZoneRun:
    """The zone junction as two explicit solvers exchanging interface forces (one frame each way per step).

    The sides are :func:`zone_sides`; the shared dofs are integrated on both sides with the full
    mass and the summed force. Per step (velocity Verlet): both predict u_{n+1} of all their dofs
    (the shared ones identically); each computes f_own = -K_own u_own; they swap f_own on the
    shared dofs; each sets a = f / m, the shared a = (f_own + f_other) / (m_fe + m_pd).
    """

    def __init__(self, z: ZoneJunction, dt: float, u0: np.ndarray | None = None, v0: np.ndarray | None = None):
        self.z, self.dt = z, dt
        ng = z.mass.size
        u0 = np.zeros(ng) if u0 is None else np.array(u0, float)
        v0 = np.zeros(ng) if v0 is None else np.array(v0, float)
        u0[z.fixed_dofs] = 0.0
        v0[z.fixed_dofs] = 0.0
        self.sides = []
        for side in zone_sides(z):
            minv = 1.0 / np.where(side.mass > 0, side.mass, 1.0)
            minv[side.fixed] = 0.0
            self.sides.append(
                {
                    "dofs": side.dofs,
                    "K": side.stiffness,
                    "iface": side.shared,
                    "minv": minv,
                    "u": u0[side.dofs].copy(),
                    "v": v0[side.dofs].copy(),
                }
            )
        self._forces()
        self._accel()

    def _forces(self) -> None:
        for s_ in self.sides:
            s_["f"] = -(s_["K"] @ s_["u"])
        fe, pd = self.sides
        # one frame each way: the partial interface forces
        f_from_pd = pd["f"][pd["iface"]].copy()
        f_from_fe = fe["f"][fe["iface"]].copy()
        fe["f"][fe["iface"]] = fe["f"][fe["iface"]] + f_from_pd
        pd["f"][pd["iface"]] = pd["f"][pd["iface"]] + f_from_fe

    def _accel(self) -> None:
        for s_ in self.sides:
            s_["a"] = s_["f"] * s_["minv"]

    def step(self) -> None:
        dt = self.dt
        for s_ in self.sides:
            s_["v"] = s_["v"] + 0.5 * dt * s_["a"]
            s_["u"] = s_["u"] + dt * s_["v"]
        self._forces()
        self._accel()
        for s_ in self.sides:
            s_["v"] = s_["v"] + 0.5 * dt * s_["a"]

    def global_u(self) -> np.ndarray:
        """Displacement (m) on the global dofs (the PD side's copy on the interface)."""
        u = np.zeros(self.z.mass.size)
        for s_ in self.sides:
            u[s_["dofs"]] = s_["u"]
        return u

    def interface_mismatch(self) -> float:
        """max |u_FE - u_PD| and |v_FE - v_PD| (m, m/s) on the interface: 0 bitwise."""
        fe, pd = self.sides
        return float(
            max(
                np.abs(fe["u"][fe["iface"]] - pd["u"][pd["iface"]]).max(),
                np.abs(fe["v"][fe["iface"]] - pd["v"][pd["iface"]]).max(),
            )
        )


# ----------------------------------------------------------------------------------------------
# SPEC case plate_wave as pure numerics
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlateWave:
    """Case parameters (SI)."""

    Lx: float = 0.2
    Ly: float = 0.1
    x_I: float = 0.1
    A: float = 1e-5
    tau: float = 2e-5
    t0: float = 8e-5
    t_R: float = 4.9e-4
    dt: float = 1e-6
    E: float = 1e9
    rho: float = 7800.0
    h: float = 1e-3
    m: float = 3.015

    def drive(self, t: float) -> float:
        """Prescribed u_x (m) at time t (s)."""
        return self.A * math.exp(-(((t - self.t0) / self.tau) ** 2))


def _drive_dofs(x: np.ndarray, case: PlateWave, delta: float) -> np.ndarray:
    nodes = np.flatnonzero(x[:, 0] >= case.Lx - delta - 1e-9 * case.Lx)
    return dofs_of(nodes, 2, (0,))


def zone_drive_dofs(z: ZoneJunction, case: PlateWave, dx_pd: float) -> np.ndarray:
    """The x dofs of the zone junction's nodes within the PD horizon m dx_pd (m) of the driven edge x = Lx."""
    return _drive_dofs(z.x, case, case.m * dx_pd)


def driven_plain_run(j: PlainJunction, case: PlateWave) -> PlainSchwarzRun:
    """The plain junction's Schwarz run at ``case.dt`` from rest, the case's drive on the PD nodes within delta of
    x = Lx (no critical-step check: the studies choose dt)."""
    dd = _drive_dofs(j.pd.x, case, j.pd.delta)
    ones = np.ones(dd.size)
    return PlainSchwarzRun(j, case.dt, drive=(dd, lambda t: case.drive(t) * ones), dt_critical=math.inf)


def _run(solver: CentralDifferenceSolver, case: PlateWave, n_drive: int, t_out: float) -> None:
    steps = int(round(t_out / case.dt))
    ones = np.ones(n_drive)
    for n in range(steps):
        solver.set_interface("drive", case.drive((n + 1) * case.dt) * ones)
        solver.step()
        solver.commit()


def reference_pd(case: PlateWave, dx: float, t_out: float | None = None, **pd_options) -> tuple[np.ndarray, np.ndarray]:
    """Full PD over the plate (fictitious fixed layers at x < 0): nodes [n, 2] (m), u(t_out) [n, 2] (m)."""
    t_out = case.t_R if t_out is None else t_out
    p = build_pd_plate(
        case.Lx, case.Ly, dx, case.E, case.rho, case.h, case.m, periodic_y=True, fix_x0=True, **pd_options
    )
    dd = _drive_dofs(p.x, case, p.delta)
    s = plate_solver(p, case.dt, kind="pd", name="pd-ref", drive_dofs=dd)
    _run(s, case, dd.size, t_out)
    keep = p.x[:, 0] > -1e-12
    return p.x[keep], s.u.reshape(-1, 2)[keep]


def reference_fe(case: PlateWave, dx: float, t_out: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Full FE over the plate, drive on the edge x = Lx: nodes [n, 2] (m), u(t_out) [n, 2] (m)."""
    t_out = case.t_R if t_out is None else t_out
    f = build_fe_plate(case.Lx, case.Ly, dx, case.E, case.rho, case.h, periodic_y=True, fix_x0=True)
    dd = _drive_dofs(f.x, case, 0.0)
    s = plate_solver(f, case.dt, kind="fe", name="fe-ref", drive_dofs=dd)
    _run(s, case, dd.size, t_out)
    return f.x, s.u.reshape(-1, 2)


def coupled_plain(
    case: PlateWave, dx_pd: float, dx_fe: float, t_out: float | None = None, calibration: str | None = None
):
    """Plain Dirichlet-Dirichlet Schwarz junction: (x_FE, u_FE over FE free + Gamma_2, x_PD, u_PD over PD nodes)."""
    t_out = case.t_R if t_out is None else t_out
    j = build_plain_junction(
        case.Lx,
        case.Ly,
        case.x_I,
        dx_pd,
        dx_fe,
        case.E,
        case.rho,
        case.h,
        case.m,
        periodic_y=True,
        calibration=calibration,
    )
    r = driven_plain_run(j, case)
    for _ in range(int(round(t_out / case.dt))):
        r.step()
    return j.fe.x, r.fe.u.reshape(-1, 2), j.pd.x, r.pd.u.reshape(-1, 2)


def coupled_zone(
    case: PlateWave,
    dx_pd: float,
    dx_fe: float,
    length: float,
    t_out: float | None = None,
    calibration: str | None = None,
):
    """Graded-zone junction (monolithic; the partitioned form is the same scheme): (x [n, 2], u [n, 2])."""
    t_out = case.t_R if t_out is None else t_out
    z = build_zone_junction(
        case.Lx,
        case.Ly,
        case.x_I,
        length,
        dx_pd,
        dx_fe,
        case.E,
        case.rho,
        case.h,
        case.m,
        periodic_y=True,
        calibration=calibration,
    )
    dd = zone_drive_dofs(z, case, dx_pd)
    s = plate_solver(z, case.dt, drive_dofs=dd)
    _run(s, case, dd.size, t_out)
    return z.x, s.u.reshape(-1, 2)


def max_difference(x_c, u_c, x_ref, u_ref, dx, select) -> float:
    """max |u_c - u_ref| (m, Euclidean) over the nodes of x_c where ``select(x)`` holds and the reference has a node."""
    ic, ir = match_nodes(x_c, x_ref, 1e-2 * dx)
    s = select(x_c[ic])
    if not np.any(s):
        return float("nan")
    return float(np.max(np.linalg.norm(u_c[ic][s] - u_ref[ir][s], axis=1)))


# ----------------------------------------------------------------------------------------------
# energy invariant and a critical-step bound (tests and bench/plate_study.py)
# ----------------------------------------------------------------------------------------------
def modified_energy(solver: CentralDifferenceSolver, dt: float) -> float:
    """The exact discrete invariant (J) of velocity Verlet for M a = -K u (K symmetric):

        H = 1/2 v.M v + 1/2 u.K u - dt^2 / 8 a.M a

    (for one mode: 1/2 v^2 + 1/2 w^2 u^2 (1 - w^2 dt^2 / 4)); constant to round-off for any
    dt below the critical one, while T + U oscillates by O((w dt)^2).
    """
    e = solver.energies()
    a = solver.fields()["a"].reshape(-1)  # per dof
    return e["total"] - dt * dt / 8.0 * float(np.dot(solver.mass, a * a))


def gershgorin_time_step(mass: np.ndarray, stiffness: sp.spmatrix, free: np.ndarray) -> float:
    """Conservative critical time step (s) from Gershgorin's bound on omega_max^2 (a lower bound
    of the exact one; for the bond-based PD bar SPEC's sqrt(2 rho / sum_j c beta_j V_j / |xi_j|))."""
    k = sp.csr_matrix(stiffness)
    rowsum = np.asarray(abs(k).sum(axis=1)).ravel()
    bound = np.max(rowsum[free] / mass[free]) if np.any(free) else 0.0
    return math.inf if bound <= 0 else 2.0 / math.sqrt(bound)
