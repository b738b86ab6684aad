"""2D PD/FE junctions: the plain Dirichlet-Dirichlet junction (unstable) and the graded zone (stable).

Small plate of SPEC "2D": 0.04 x 0.02 m, x = 0 fixed, other edges free, x_I = 0.02 m.
"""

import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from pdfe.reproduction.plate_experiments import (
    PartitionedZoneRun,
    PlainSchwarzRun,
    build_plain_junction,
    bump_start,
    modified_energy,
    plain_effective_operator,
    plate_solver,
    random_start_norms,
    transverse_growth_rates,
)
from pdfe.reproduction.schwarz_spectra import discrete_growth_rate, growth_rate
from pdfe.solvers.couplings.plate_junction import build_zone_junction, lattice_D
from pdfe.solvers.plate.fe import build_fe_plate
from pdfe.solvers.plate.pd import build_pd_plate, dofs_of

DT = 1e-6
TRANSIT = 0.04 / math.sqrt(1e9 / (7800 * (1 - 1 / 9)))  # one P-wave transit of the small plate (s)


def _time_domain_growth(j, steps, fit_from):
    """Growth rate (1/s) of the random start's norm, log-linear fit from ``fit_from`` (s) on."""
    ts, ln = random_start_norms(j, DT, steps)
    return np.polyfit(ts[ts >= fit_from], ln[ts >= fit_from], 1)[0]


def test_plain_junction_non_matching_small_plate_grows():
    """The reduced twin of the SPEC plate's study below: FE 2 mm / PD 1 mm on a 0.02 x 0.01 plate (x_I = 0.01,
    290 free dofs): complex pairs, max |Im sqrt(lambda)| = 1618.0 1/s, central differences at dt = 1e-6 s
    1636.6 1/s (discrete roots), the random start's norm grows at that rate (fit over 5-10 ms: -0.5 %)."""
    j = build_plain_junction(Lx=0.02, Ly=0.01, x_I=0.01, dx_fe=2e-3)
    lam = np.linalg.eigvals(plain_effective_operator(j)[0])
    assert abs(growth_rate(lam) - 1618.0) < 1.0
    gd = discrete_growth_rate(lam, DT)
    assert abs(gd - 1636.6) < 1.0
    assert abs(_time_domain_growth(j, 10000, 0.005) / gd - 1) < 0.015


@pytest.mark.slow
def test_plain_junction_non_matching_grows_as_spec():
    """FE 2 mm / PD 1 mm: A_eff has complex pairs, max |Im sqrt(lambda)| = 822.8 1/s (SPEC about 820);
    central differences at dt = 1e-6 s grow at 834.8 1/s (discrete roots), measured 831 1/s from a
    random start (fit over 10-20 ms). Reduced twin: test_plain_junction_non_matching_small_plate_grows."""
    j = build_plain_junction(dx_fe=2e-3)
    A, F, P = plain_effective_operator(j)
    lam = np.linalg.eigvals(A)
    g = growth_rate(lam)
    assert abs(g - 822.8) < 1.0
    gd = discrete_growth_rate(lam, DT)
    assert abs(gd - 834.8) < 1.0
    assert abs(_time_domain_growth(j, 20000, 0.01) / gd - 1) < 0.015


def test_plain_junction_matching_small_plate_grows():
    """Matching grids on a 0.02 x 0.01 plate (x_I = 0.01): growth 374.6 1/s, confirmed in the time domain."""
    j = build_plain_junction(Lx=0.02, Ly=0.01, x_I=0.01, dx_fe=1e-3)
    lam = np.linalg.eigvals(plain_effective_operator(j)[0])
    assert abs(growth_rate(lam) - 374.6) < 0.5
    assert abs(_time_domain_growth(j, 24000, 0.012) / discrete_growth_rate(lam, DT) - 1) < 0.02


def test_plain_junction_1d_limit_is_stable_oblique_modes_grow():
    """Periodic in y, matching grids: the y-independent block (the 1D limit) has a real spectrum, as in
    1D; the growth sits in oblique modes with k_y dx = 0.63 and 0.94 (SPEC plate: 53.5 and 211.1 1/s,
    the latter the full operator's 211.1 1/s). On a 0.03 x 0.01 plate (x_I = 0.015) the blocks
    reproduce the full eigenvalue computation (120.8 1/s at k_y dx = 0.63)."""
    j = build_plain_junction(Lx=0.03, Ly=0.01, x_I=0.015, periodic_y=True)
    ky, g = transverse_growth_rates(j)
    full = growth_rate(np.linalg.eigvals(plain_effective_operator(j)[0]))
    assert g[0] < 1e-6 and abs(g.max() - full) < 1e-6 * full and abs(full - 120.84) < 0.01
    j = build_plain_junction(periodic_y=True)
    ky, g = transverse_growth_rates(j)
    assert g[0] < 1e-6 and g[1] < 1e-6
    np.testing.assert_allclose(g[2:4], [53.5, 211.1], atol=0.1)
    assert np.all(g[4:] < 1e-6)


@pytest.mark.slow
def test_plain_junction_matching_grows_as_spec():
    """FE 1 mm / PD 1 mm on the SPEC plate: 157.9 1/s (SPEC about 160); time domain 160-161 1/s."""
    j = build_plain_junction(dx_fe=1e-3)
    lam = np.linalg.eigvals(plain_effective_operator(j)[0])
    assert abs(growth_rate(lam) - 157.9) < 0.5
    gd = discrete_growth_rate(lam, DT)
    assert abs(_time_domain_growth(j, 160000, 0.04) / gd - 1) < 0.02


def test_plain_junction_energy_grows_over_100_transits():
    """The bump start, 100 P transits (10.5 ms): the summed energy of both sides ends 19.5 % above
    its start at matching grids (max deviation 32 %), 6e4 times above with FE 2 mm."""
    for dxf, lo, hi in ((1e-3, 1.1, 1.3), (2e-3, 1e4, 1e6)):
        j = build_plain_junction(dx_fe=dxf)
        r = PlainSchwarzRun(j, DT, u0_fe=bump_start(j.fe.x), u0_pd=bump_start(j.pd.x), dt_critical=math.inf)
        e0 = r.energy()
        for _ in range(int(math.ceil(100 * TRANSIT / DT))):
            r.step()
        assert lo < r.energy() / e0 < hi


@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
@pytest.mark.parametrize("length", [0.0, 0.004])
def test_zone_patch_test_exact_when_tensors_agree(dx_fe, length):
    """FE tensor = the PD lattice's long-wave tensor: any linear field passes the zone with zero force
    on every node whose stencil is inside the plate (round-off, 2e-14 of the edge reactions), with
    hanging nodes at FE 2 mm too. With the isotropic FE tensor the 3 % C11 mismatch shows (1 %)."""
    kw = dict(Lx=0.04, Ly=0.02, x_I=0.025, length=length, dx_fe=dx_fe)
    z = build_zone_junction(D_fe=lattice_D(1e9, 1e-3, 1e-3), **kw)
    x = z.x
    u = np.column_stack([1e-3 * x[:, 0] + 2e-4 * x[:, 1], -3e-4 * x[:, 1] + 2e-4 * x[:, 0]]).ravel()
    inner = (x[:, 0] > 1e-3) & (x[:, 0] < 0.035) & (x[:, 1] > 0.005) & (x[:, 1] < 0.015)
    r = (z.stiffness @ u).reshape(-1, 2)
    assert np.abs(r[inner]).max() <= 1e-13 * np.abs(r).max()
    r = (build_zone_junction(**kw).stiffness @ u).reshape(-1, 2)
    assert np.abs(r[inner]).max() > 1e-3 * np.abs(r).max()
    # isotropic calibration of PD + isotropic FE: exact as well
    z = build_zone_junction(calibration="isotropic", **kw)
    r = (z.stiffness @ u).reshape(-1, 2)
    assert np.abs(r[inner]).max() <= 1e-13 * np.abs(r).max()


def test_zone_weights_and_limits():
    """omega rises monotonically from 0 to 1 and is 1 at every cut right of x_I; the bonds' weights lie
    in [0, 1]; rows of nodes beyond the zone are the full PD rows, rows left of it the FE rows."""
    z = build_zone_junction(Lx=0.04, Ly=0.02, x_I=0.025, length=0.006, dx_fe=2e-3)
    w = z.weights
    xc = np.arange(0.0, 0.04, 1e-3) + 5e-4
    om = w.omega(xc)
    assert np.all(np.diff(om) >= -1e-15) and om[0] == 0 and np.all(om[xc > 0.025] == 1.0)
    assert np.all(om[(xc > 0.0165) & (xc < 0.0235)] > 0) and np.all(om[(xc > 0.0165) & (xc < 0.0235)] < 1)
    for p in range(4):
        b = w.bond(np.full(xc.size, p), xc)
        assert np.all((b >= 0) & (b <= 1))
    # PD rows: nodes with x >= x_I + delta + dx see only unit-weight bonds, as in a full PD plate
    pd = build_pd_plate(0.04, 0.02, 1e-3)
    sel = np.flatnonzero(z.x[:, 0] > 0.025 + 4.1e-3)
    ref = np.array([int(round(x / 1e-3)) * 21 + int(round(y / 1e-3)) for x, y in z.x[sel]])
    kz = z.stiffness[dofs_of(sel)].toarray()
    kr = pd.stiffness[dofs_of(ref)].toarray()
    # map columns: global node -> PD node
    col = np.full(z.x.shape[0], -1)
    onpd = np.flatnonzero(np.abs(z.x[:, 0] / 1e-3 - np.rint(z.x[:, 0] / 1e-3)) < 1e-6)
    col[onpd] = np.rint(z.x[onpd, 0] / 1e-3).astype(int) * 21 + np.rint(z.x[onpd, 1] / 1e-3).astype(int)
    kz_on_pd = np.zeros_like(kr)
    for a in range(2):
        kz_on_pd[:, dofs_of(col[onpd], 2, (a,))] += kz[:, dofs_of(onpd, 2, (a,))]
    assert np.abs(kz_on_pd - kr).max() <= 1e-12 * np.abs(kr).max()
    # FE rows: coarse nodes left of x_a - dx_fe are the FE plate's rows
    fe = build_fe_plate(z.x_a, 0.02, 2e-3, fix_x0=True)
    nf = fe.x.shape[0]
    sel = np.flatnonzero(fe.x[:, 0] < z.x_a - 2.5e-3)
    d = dofs_of(sel)
    assert abs(z.stiffness[d][:, : 2 * nf] - fe.stiffness[d]).max() <= 1e-12 * abs(fe.stiffness).max()
    assert z.stiffness[d][:, 2 * nf :].nnz == 0 or abs(z.stiffness[d][:, 2 * nf :]).max() == 0


@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_zone_spectrum_real_stable_and_critical_step(dx_fe):
    """K symmetric, M^-1 K positive definite on the free dofs (M^-1/2 K M^-1/2 has a Cholesky factor): real
    frequencies, growth 0. The non-symmetric eigen-solver's round-off leaves |Im sqrt(lambda)| < 1 1/s (the plain
    junction: 158 and 823 1/s). Critical step 2 / sqrt(lambda_max) (Lanczos, to round-off) 2.64e-6 (1 mm) and
    3.04e-6 s (2 mm, sharp zone) >= FE's 2.63e-6."""
    z = build_zone_junction(dx_fe=dx_fe)
    K = z.stiffness
    assert abs(K - K.T).max() <= 1e-15 * abs(K).max()
    idx = np.flatnonzero(z.free)
    s = sp.diags(1 / np.sqrt(z.mass[idx]))
    ks = s @ K[idx][:, idx] @ s
    ks = sp.csr_matrix(0.5 * (ks + ks.T))
    np.linalg.cholesky(ks.toarray())  # raises LinAlgError unless positive definite
    lam_max = eigsh(ks, k=1, which="LA", v0=np.ones(idx.size), return_eigenvectors=False)[0]
    assert 2 / math.sqrt(lam_max) >= 2.63e-6
    # the general (non-symmetric) eigen-solver on M^-1 K, on the 0.02 x 0.01 plate (cheap)
    zs = build_zone_junction(Lx=0.02, Ly=0.01, x_I=0.012, dx_fe=dx_fe)
    i2 = np.flatnonzero(zs.free)
    lam_ns = np.linalg.eigvals(zs.stiffness[i2][:, i2].toarray() / zs.mass[i2, None])
    assert growth_rate(lam_ns) < 1.0


@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_zone_energy_conserved_over_100_transits(dx_fe):
    """Bump start, 100 P transits: the velocity-Verlet invariant constant to 4e-15 (round-off); T + U
    within its O(dt^2 w^2) oscillation of 0.6 %, no drift."""
    z = build_zone_junction(dx_fe=dx_fe)
    s = plate_solver(z, DT, u0=bump_start(z.x))
    h0, e0 = modified_energy(s, DT), s.energies()["total"]
    hdev = edev = 0.0
    for n in range(int(math.ceil(100 * TRANSIT / DT))):
        s.step()
        s.commit()
        if n % 50 == 0:
            hdev = max(hdev, abs(modified_energy(s, DT) / h0 - 1))
            edev = max(edev, abs(s.energies()["total"] / e0 - 1))
    assert hdev < 1e-13
    assert edev < 0.01


@pytest.mark.parametrize("split,n_shared", [("column", None), ("band", None)])
@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_partitioned_zone_equals_monolithic(dx_fe, split, n_shared):
    """Force exchange on the shared nodes (one frame each way per step): the two copies of the
    interface state stay bitwise equal, and the run equals the monolithic one to round-off.
    'column': 21 (FE 1 mm) or 11 (FE 2 mm) shared nodes; 'band': the 8 columns 18..25 mm (168 nodes)."""
    z = build_zone_junction(length=0.004, dx_fe=dx_fe, x_I=0.025, split=split)
    if split == "column":
        assert z.interface_nodes.size == (21 if dx_fe == 1e-3 else 11)
        assert np.all(np.isclose(z.x[z.interface_nodes, 0], z.x_a))
    else:
        xs = np.unique(np.round(z.x[z.interface_nodes, 0], 9))
        assert xs.min() >= z.x_a - 1e-12 and xs.max() <= z.x_I + 1e-12 and xs.size == 8
        assert abs(z.K_pd).sum() > 0 and abs(z.K_fe).sum() > 0
    u0 = bump_start(z.x)
    r = PartitionedZoneRun(z, DT, u0=u0)
    s = plate_solver(z, DT, u0=u0)
    for _ in range(1500):
        r.step()
        s.step()
        s.commit()
        assert r.interface_mismatch() == 0.0
    assert np.abs(r.global_u() - s.u).max() <= 1e-12 * np.abs(s.u).max()
