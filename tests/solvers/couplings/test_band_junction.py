"""The PD band of the graded fracture junction (FE on both sides, ``coupling.x_interface_right``; docs/adaptive.md)
on the reduced crack-branching plate: geometry and mirror symmetry, mass, tractions, the patch test, the critical
step, the partitioned pair's energy, full PD inside the band."""

import numpy as np
import pytest
from test_fracture_junction import REDUCED, _assert_patch_test, _pair_energy_drifts, _side_and_full_forces

from pdfe.cases import load_case
from pdfe.solvers.couplings.fracture_junction import build_fracture_junction, fracture_layout, fracture_sides
from pdfe.solvers.plate.pd import dofs_of
from pdfe.solvers.plate.pmb import NO_FAIL

X_RIGHT = "coupling.x_interface_right=0.006"


def band(*extra):
    return load_case("crack_branching", REDUCED + [X_RIGHT] + list(extra))


@pytest.fixture(scope="module")
def junction():
    return build_fracture_junction(band())


def test_band_layout_is_the_junction_mirrored(junction):
    c = band()
    j, g, dx, dxf = junction, c.geometry, c.pd.dx, c.fe.dx
    lay = fracture_layout(c)
    assert lay.band and j.x_b == lay.x_b and j.x_Ib == 0.006
    # x_b is x_a mirrored about the band: the same distance from its interface, on the PD lattice
    assert j.x_b - j.x_Ib == pytest.approx(j.x_I - j.x_a, abs=1e-12)
    assert np.isclose((j.x_b - g.x0) / dx % 1.0, 0.5)
    nl, nr = j.n_tied_left, j.n_tied_right
    assert nl == nr == lay.rows.size
    assert np.all(j.pmb_x[:nl, 0] == j.x_a) and np.all(j.pmb_x[-nr:, 0] == j.x_b)
    assert np.all((j.x[j.fine, 0] > j.x_a) & (j.x[j.fine, 0] < j.x_b))
    coarse = j.x[: j.n_coarse, 0]
    assert np.all((coarse <= j.x_a + 1e-12) | (coarse >= j.x_b - 1e-12))
    # the bond weights: mirror images of each other about the band's centre (bond by bond)
    ctr = 0.5 * (j.x_a + j.x_b)
    mid = 0.5 * (j.pmb_x[j.bonds.i] + j.pmb_x[j.bonds.j]) - [ctr, 0.0]
    xi = np.rint(j.bonds.xi / dx).astype(int)
    xi[xi[:, 0] < 0] *= -1  # a bond's vector up to its sign: x-component >= 0, then |y| when it is 0
    xi[xi[:, 0] == 0, 1] = np.abs(xi[xi[:, 0] == 0, 1])

    def keys(mx, yi):
        return [(a, b, c, d) for a, b, c, d in zip(np.rint(2 * mx / dx), np.rint(2 * mid[:, 1] / dx), xi[:, 0], yi)]

    weight = dict(zip(keys(mid[:, 0], xi[:, 1]), j.bonds.g))
    mirrored = np.array([weight.get(k, np.nan) for k in keys(-mid[:, 0], np.where(xi[:, 0] == 0, xi[:, 1], -xi[:, 1]))])
    zones = np.abs(mid[:, 0]) > 0.5 * (j.x_b - j.x_a) - 2 * c.delta  # the bonds of both zones and next to them
    assert zones.sum() > 1000 and np.all(np.abs(mirrored[zones] - j.bonds.g[zones]) < 1e-14)
    assert np.all(j.states[j.bonds.g < 1] & NO_FAIL) and np.any(j.bonds.g[j.bonds.j >= j.pmb_x.shape[0] - nr] < 1)
    # the shared columns: x_a (the notch node twice), then x_b, as the handshake expects
    assert np.array_equal(j.x[j.column], lay.column_x(c))
    assert np.count_nonzero(j.x[j.column, 0] == j.x_b) == lay.ys_c.size
    assert 0.5 * dxf < lay.xs_r[1] - lay.xs_r[0] <= 1.5 * dxf + 1e-12 and lay.xs_r[-1] == pytest.approx(g.x0 + g.Lx)


def test_band_mass_tractions_symmetry(junction):
    c = band()
    j, g, h, s = junction, c.geometry, c.geometry.h, 4e6
    assert np.all(j.mass > 0)
    assert j.mass.sum() / 2 == pytest.approx(c.material.rho * h * g.Lx * g.Ly, rel=1e-13)
    assert np.array_equal(j.m_fe + j.m_pd, j.mass) and np.all(j.m_fe[dofs_of(j.column)] == 0)
    f = (j.f_fe + j.f_pd).reshape(-1, 2)
    assert f[:, 1][f[:, 1] > 0].sum() == pytest.approx(s * h * g.Lx, rel=1e-13)
    assert f[:, 1][f[:, 1] < 0].sum() == pytest.approx(-s * h * g.Lx, rel=1e-13)
    assert np.all(f[j.column] == 0)
    K = j.K_fe + j.K_zone
    assert abs(K - K.T).max() <= 1e-14 * abs(K).max()
    fe, pd = fracture_sides(j)
    assert np.array_equal(np.intersect1d(fe.nodes, pd.nodes), np.sort(j.column))
    kin = np.zeros_like(j.mass)
    kin[dofs_of(fe.nodes)] += fe.kinetic_mass
    kin[dofs_of(pd.nodes)] += pd.kinetic_mass
    assert np.array_equal(kin, j.mass)


@pytest.mark.parametrize("cracked", [False, True])
def test_band_patch_test(cracked):
    """Uniform strain: no force away from the free edges (and the notch) across both zones; exact with the
    lattice's long-wave tensor in FE, within the graded material's 5.5e-3 with plane stress."""
    _assert_patch_test(band() if cracked else band("cracks=[]"), cracked)


def test_band_critical_step_is_the_one_sided_junctions(junction):
    """The mirrored zone has the same highest mode: the band's critical step is the one-sided junction's (76.21 against
    76.31 ns: 0.12 % lower, the right coarse mesh's first element differs), SPEC's 67 ns at 88 % of it."""
    one = build_fracture_junction(load_case("crack_branching", REDUCED))
    assert junction.critical_time_step == pytest.approx(one.critical_time_step, rel=2e-3)
    assert band().time.dt / junction.critical_time_step == pytest.approx(0.879, abs=0.005)
    # each zone's highest mode is local: a strip of 4 delta either side of its tied column gives it (a moved band's
    # critical step, solvers/plate/repartition.py), the smaller of the two the whole operator's to 1e-9
    from pdfe.solvers.plate.repartition import strip_critical_step

    d = band().delta
    strips = [strip_critical_step(junction, x, 4 * d) for x in (junction.x_a, junction.x_b)]
    assert min(strips) == pytest.approx(junction.critical_time_step, rel=1e-9)


def test_band_pd_side_equals_full_pd_inside_the_band():
    """The band's PD force on nodes farther than delta + dx from both zones is the full-PD plate's, bitwise."""
    c = band()
    x, fine, f_side, f_full = _side_and_full_forces(c, 5)
    m = c.delta + c.pd.dx
    far = fine & (x[:, 0] > c.coupling.x_interface + m) & (x[:, 0] < c.coupling.x_interface_right - m)
    assert far.sum() > 500
    assert np.array_equal(f_side[far], f_full[far])


def test_band_pair_conserves_the_discrete_energy():
    """G0 very large, no notch: the partitioned band (FE, PD, FE; two shared columns) conserves velocity Verlet's
    invariant up to the PMB law's nonlinearity (as the one-sided junction: it scales with the load)."""
    drift = _pair_energy_drifts(band, "coupling.x_interface_right=0.003")
    assert drift[0] < 1e-7 and drift[1] < 0.2 * drift[0]
