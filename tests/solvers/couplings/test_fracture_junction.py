"""The graded fracture junction (solvers/couplings/fracture_junction.py) on a reduced crack-branching plate:
geometry, mass, tractions, the notch in both models, the patch test, the critical step, energy, full PD far away."""

import numpy as np
import pytest
from crack_plates import REDUCED_CRACK

from pdfe.cases import load_case
from pdfe.solvers.couplings.fracture_junction import build_fracture_junction, fracture_layout, fracture_sides
from pdfe.solvers.plate.pd import dofs_of
from pdfe.solvers.plate.pmb import BROKEN, NO_FAIL

#: SPEC's plate reduced to 40 x 16 mm (the notch to the centre, 4 MPa so that it breaks early), x_I = -10 mm
REDUCED = REDUCED_CRACK


def reduced(*extra):
    return load_case("crack_branching", REDUCED + list(extra))


@pytest.fixture(scope="module")
def junction():
    return build_fracture_junction(reduced())


def test_layout_mass_and_numbering(junction):
    c = reduced()
    j, g, dx, dxf = junction, c.geometry, c.pd.dx, c.fe.dx
    lay = fracture_layout(c)
    # x_a: a column of the case's PD lattice, the leftmost node of a bond of positive weight (the tied column)
    assert np.isclose((j.x_a - g.x0) / dx % 1.0, 0.5) and j.x_a == lay.x_a
    assert np.all(j.pmb_x[: j.n_tied, 0] == j.x_a) and np.any(j.bonds.i < j.n_tied)
    assert np.all(j.x[j.fine, 0] > j.x_a) and np.all(j.x[: j.n_coarse, 0] <= j.x_a + 1e-12)
    assert 0.5 * dxf < j.coarse_last_width <= 1.5 * dxf + 1e-12
    # lumped mass: positive, and the plate's rho h Lx Ly exactly (half cells of the tied column on the coarse column)
    assert np.all(j.mass > 0)
    assert j.mass.sum() / 2 == pytest.approx(c.material.rho * g.h * g.Lx * g.Ly, rel=1e-13)
    assert np.array_equal(j.m_fe + j.m_pd, j.mass) and np.all(j.m_fe[dofs_of(j.column)] == 0)
    # the fine nodes are the full PD grid's, in its order
    from pdfe.solvers.plate.factory import plate_grid

    full = plate_grid(c)
    assert np.array_equal(j.pmb_x, full[full[:, 0] > j.x_a - 1e-12])
    # the shared column: by y, the notch node twice (lower copy first), as the handshake expects
    cx = j.x[j.column]
    assert np.array_equal(cx, lay.column_x(c)) and np.all(np.diff(cx[:, 1]) >= 0)
    assert np.count_nonzero(cx[:, 1] == 0.0) == 2


def test_tractions_total_and_tributary(junction):
    c = reduced()
    j, g, dx, h, s = junction, c.geometry, c.pd.dx, c.geometry.h, 4e6
    f = (j.f_fe + j.f_pd).reshape(-1, 2)
    assert f[:, 1][f[:, 1] > 0].sum() == pytest.approx(s * h * g.Lx, rel=1e-13)
    assert f[:, 1][f[:, 1] < 0].sum() == pytest.approx(-s * h * g.Lx, rel=1e-13)
    assert np.all(f[:, 0] == 0) and np.all(f[j.column] == 0)  # normal tractions; none on the shared column
    top = np.flatnonzero((np.abs(j.x[:, 1] - (g.y0 + g.Ly)) < 1e-12) & (np.arange(j.x.shape[0]) < j.n_coarse))
    xs = np.sort(j.x[top, 0])
    interior = top[(j.x[top, 0] > g.x0) & (j.x[top, 0] < xs[-2] - 1e-12)]
    assert np.allclose(f[interior, 1], s * h * c.fe.dx, rtol=1e-12)  # FacetBasis: the exact tributary lengths
    corner = top[np.argmin(j.x[top, 0])]
    assert f[corner, 1] == pytest.approx(s * h * c.fe.dx / 2, rel=1e-12)
    row = np.flatnonzero(np.abs(j.x[:, 1] - (g.y0 + g.Ly - dx / 2)) < 1e-12)
    assert np.allclose(np.sort(f[row, 1])[:-1], s * h * dx, rtol=1e-12)  # PD: sigma dx h per outermost-row node


def test_notch_in_both_models(junction):
    c = reduced()
    j, dxf = junction, c.fe.dx
    # FE: every coarse node on the notch line (x <= x_a) split in two; no element joins an upper and a lower copy
    on_line = np.flatnonzero(j.x[: j.n_coarse, 1] == 0.0)
    assert on_line.size == 2 * j.split.shape[0] and np.isclose(j.x[j.split[:, 0], 0].max(), j.x_a)
    K = j.K_fe.tocsr()
    for up, lo in j.split:
        assert abs(K[dofs_of([up])][:, dofs_of([lo])]).max() == 0
    # the tie: fine rows just above the notch tie to upper copies, those just below to lower copies
    T = j.tie[: 2 * j.n_tied].tocsr()
    above = np.flatnonzero(np.isclose(j.pmb_x[: j.n_tied, 1], c.pd.dx / 2))[0]
    below = np.flatnonzero(np.isclose(j.pmb_x[: j.n_tied, 1], -c.pd.dx / 2))[0]
    up, lo = j.split[np.argmax(j.x[j.split[:, 0], 0])]
    assert T[2 * above + 1, 2 * up + 1] > 0 and T[2 * above + 1, 2 * lo + 1] == 0
    assert T[2 * below + 1, 2 * lo + 1] > 0 and T[2 * below + 1, 2 * up + 1] == 0
    # PD: bonds across the notch broken at t = 0, the zone's too; the zone's bonds never break
    xi, xj = j.pmb_x[j.bonds.i], j.pmb_x[j.bonds.j]
    across = (np.sign(xi[:, 1]) != np.sign(xj[:, 1])) & (np.maximum(xi[:, 0], xj[:, 0]) < 0)
    assert np.all(j.states[across] & BROKEN) and np.any(across & (j.bonds.g < 1))
    assert np.all(j.states[j.bonds.g < 1] & NO_FAIL)
    assert j.n_cut_elements > 0 and dxf > 0


def _patch_residual(j, c, eps, away_from_notch: bool) -> tuple[float, float]:
    K = j.linear_stiffness()
    f = (K @ (j.x @ eps.T).ravel()).reshape(-1, 2)
    g, m = c.geometry, c.delta + c.fe.dx + c.pd.dx
    x = j.x
    inner = (x[:, 0] > g.x0 + 2 * c.fe.dx) & (x[:, 0] < g.x0 + g.Lx - m)
    inner &= (x[:, 1] > g.y0 + m) & (x[:, 1] < g.y0 + g.Ly - m)
    if away_from_notch:
        inner &= np.abs(x[:, 1]) > m
    return float(np.abs(f[inner]).max() / np.abs(f).max()), float(np.abs(f).max())


def _assert_patch_test(c, cracked: bool) -> None:
    """Three uniform strains (1e-4) on case ``c``'s junction: residual < 1e-13 of the largest force with FE on the
    lattice's long-wave tensor, between 1e-4 and 1e-2 with plane stress (away from the notch when ``cracked``)."""
    from pdfe.solvers.couplings.plate_junction import lattice_D

    D = lattice_D(c.material.E, c.geometry.h, c.pd.dx, c.pd.horizon_factor)
    exact, standard = build_fracture_junction(c, D), build_fracture_junction(c)
    for eps in (np.array([[1e-4, 0], [0, 0]]), np.array([[0, 0], [0, 1e-4]]), np.array([[0, 1e-4], [1e-4, 0]])):
        assert _patch_residual(exact, c, eps, cracked)[0] < 1e-13
        assert 1e-4 < _patch_residual(standard, c, eps, cracked)[0] < 1e-2


def _side_and_full_forces(c, seed: int):
    """The PD side's PMB force and the full-PD plate's on case ``c`` at one random displacement (normal, 1e-7 m,
    ``seed``) of the full plate, copied to the side's nodes on the full lattice: (side nodes x [n, 2] (m), mask of
    those on the full lattice, side force [n, 2] (N), full force at the same nodes [n, 2] (N); rows off the mask
    mean nothing)."""
    from pdfe.solvers.registry import build_solver

    full = build_solver("pd", c, "reference")
    side = build_solver("pd", c, "schwarz")
    u_full = np.random.default_rng(seed).normal(scale=1e-7, size=full.x.size)
    pos = {tuple(p): k for k, p in enumerate(np.round(full.x / c.pd.dx, 6))}
    idx = np.array([pos.get(tuple(p), -1) for p in np.round(side.x / c.pd.dx, 6)])
    fine = idx >= 0
    u = np.zeros(side.x.size)
    u[dofs_of(np.flatnonzero(fine))] = u_full[dofs_of(idx[fine])]
    f_side, f_full = side.pmb_force(u).reshape(-1, 2), full.pmb_force(u_full).reshape(-1, 2)
    return side.x, fine, f_side, f_full[idx]


#: the pair-energy plate: 20 x 8 mm, no notch, G0 very large (nothing breaks), x_I = -4 mm
ELASTIC = [
    "cracks=[]",
    "material.G0=1e12",
    "geometry.Lx=0.02",
    "geometry.Ly=0.008",
    "geometry.origin=[-0.01,-0.004]",
    "coupling.x_interface=-0.004",
]


def _pair_energy_drifts(make_case, *extra: str) -> list[float]:
    """:func:`_pair_energy_drift` of ``make_case(*ELASTIC, *extra, top traction)`` at 4 and 0.4 MPa."""
    return [
        _pair_energy_drift(make_case(*ELASTIC, *extra, f"loading.tractions=[{{edge='top',sigma={sigma}}}]"))
        for sigma in (4e6, 4e5)
    ]


def _pair_energy_drift(c) -> float:
    """The partitioned pair of case ``c`` (FE and PD sides exchanging zone forces, 400 steps in chunks of 20):
    max |H - H0| over the chunks' ends relative to the largest energy, H = K + U - W - dt^2/8 a.M a summed over
    the sides (velocity Verlet's invariant, exact for a linear law)."""
    from pdfe.coupling_manager.plate_coupling import coincident_pairs
    from pdfe.protocols.transport.peer import exchange_steps, run_pair
    from pdfe.solvers.registry import build_solver

    fe, pd = build_solver("fe", c, "schwarz"), build_solver("pd", c, "schwarz")
    fi, pi = fe.describe(), pd.describe()
    w_fe = coincident_pairs(pi.layer_x("zone_force"), fi.layer_x("zone_force_in"), 1e-9)
    w_pd = coincident_pairs(fi.layer_x("zone_force"), pi.layer_x("zone_force_in"), 1e-9)
    dt = c.time.dt
    sides = fracture_sides(build_fracture_junction(c))

    def invariant():
        h = 0.0
        for s, part in zip((fe, pd), sides):
            a = s.fields()["a"].ravel()
            h += s.energies()["total"] - s.load.force @ s.u - dt * dt / 8 * a @ (part.kinetic_mass * a)
        return h

    h, e = [invariant()], []
    for k in range(0, 400, 20):
        run_pair(
            exchange_steps(fe, "zone_force", "zone_force_in", w_fe, k, 20),
            exchange_steps(pd, "zone_force", "zone_force_in", w_pd, k, 20),
        )
        h.append(invariant())
        e.append(fe.energies()["total"] + pd.energies()["total"])
    assert max(e) > 0
    return float(np.abs(np.array(h) - h[0]).max() / max(e))


@pytest.mark.parametrize("cracked", [False, True])
def test_patch_test_uniform_strain_passes_the_zone(cracked):
    """Uniform strain gives no force on any node away from the free edges (and from the notch): exact when FE has
    the lattice's long-wave tensor; with plane stress the zone grades between two tensors 3 % apart."""
    _assert_patch_test(reduced() if cracked else reduced("cracks=[]"), cracked)


def test_critical_step_limits_the_zone_length():
    """The zone's fine quads (size pd.dx) are stiffer than the PD lattice at m = 3: the shortest zone is stable at
    SPEC's 67 ns (about 88 % of its critical step), a 3 mm zone is not, and the solver builders refuse it."""
    from pdfe.solvers.integrators.stability import UnstableTimeStepError
    from pdfe.solvers.registry import build_solver

    c = reduced()
    assert c.time.dt / build_fracture_junction(c).critical_time_step == pytest.approx(0.878, abs=0.01)
    long_zone = reduced("coupling.zone_length=0.003")
    assert build_fracture_junction(long_zone).critical_time_step < long_zone.time.dt
    with pytest.raises(UnstableTimeStepError, match="coupling.zone_length"):
        build_solver("pd", long_zone, "schwarz")


def test_sides_partition_the_operator(junction):
    j = junction
    fe, pd = fracture_sides(j)
    assert np.array_equal(np.union1d(fe.nodes, pd.nodes), np.arange(j.x.shape[0]))
    assert np.array_equal(np.intersect1d(fe.nodes, pd.nodes), np.sort(j.column))
    assert np.array_equal(fe.nodes[fe.shared], j.column) and np.array_equal(pd.nodes[pd.shared], j.column)
    kin = np.zeros_like(j.mass)
    kin[dofs_of(fe.nodes)] += fe.kinetic_mass
    kin[dofs_of(pd.nodes)] += pd.kinetic_mass
    assert np.array_equal(kin, j.mass)  # every node's mass counted once
    K = j.K_fe + j.K_zone
    assert abs(K - K.T).max() <= 1e-14 * abs(K).max()


def test_pd_side_equals_full_pd_far_from_the_zone():
    """The PD side's force on nodes beyond x_I + delta + dx is the full-PD plate's, bitwise, for any displacement."""
    c = reduced()
    x, fine, f_side, f_full = _side_and_full_forces(c, 3)
    far = fine & (x[:, 0] > c.coupling.x_interface + c.delta + c.pd.dx)
    assert far.sum() > 1000
    assert np.array_equal(f_side[far], f_full[far])


def test_discrete_energy_of_the_elastic_coupled_plate_is_conserved():
    """G0 very large, no notch, the step traction: the partitioned pair conserves velocity Verlet's invariant
    K + U - W - dt^2/8 a.M a (exact for a linear law) up to the PMB law's geometric nonlinearity, which scales
    with the load (a 20 x 8 mm plate, 400 steps: 1.3e-9 of the energy at 4 MPa, 1.3e-10 at 0.4 MPa)."""
    drift = _pair_energy_drifts(reduced)
    assert drift[0] < 1e-7 and drift[1] < 0.2 * drift[0]
