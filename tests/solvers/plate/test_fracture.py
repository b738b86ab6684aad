"""Dynamic brittle fracture of the PD plate (SPEC "Fracture"): the PMB law, breaking, energies, the
fracture energy of a straight line, pre-notch and damage, and a reduced crack-branching run."""

import math

import numpy as np
import pytest

from pdfe.solvers.integrators.lumped import Drive
from pdfe.solvers.integrators.stability import critical_time_step
from pdfe.solvers.plate.branching import RAYLEIGH_SPEED, run_branching
from pdfe.solvers.plate.cracks import crossing_bonds, damage
from pdfe.solvers.plate.fracture import (
    build_fracture_plate,
    cell_centred_grid,
    lattice_critical_time_step,
)
from pdfe.solvers.plate.pd import bond_forces, find_bonds, linear_law, micromodulus, neighbour_offsets, stiffness_matrix
from pdfe.solvers.plate.pmb import BROKEN, critical_stretch, lattice_fracture_ratio

E, RHO, H, G0 = 72e9, 2440.0, 1e-3, 3.8
DELTA = 1e-3


def test_critical_stretch_of_the_benchmark():
    """s0 = sqrt(4 pi G0 / (9 E delta)) = 2.715e-4 for soda-lime glass at delta = 1 mm (SPEC)."""
    assert critical_stretch(G0, E, DELTA) == pytest.approx(2.715e-4, rel=2e-4)
    with pytest.raises(ValueError):
        critical_stretch(-1.0, E, DELTA)


def _one_bond(u_of_t, du_of_t, dt=1e-8):
    """Two nodes dx apart along x, one bond; node 0 fixed, node 1's u_x driven, u_y fixed."""
    dx = DELTA / 3
    x = np.array([[0.0, 0.0], [dx, 0.0]])
    return build_fracture_plate(
        x, dx, H, E, RHO, G0, 3, dt=dt, dt_critical=1.0, fixed=[0, 1, 3], drive=Drive((2,), u_of_t, du_of_t)
    ), dx


def test_a_bond_breaks_once_at_the_first_step_above_s0_and_never_heals():
    s0 = critical_stretch(G0, E, DELTA)
    amp, period = 2.0, 4e-6  # stretch amplitude 2 s0, then back into compression
    dx = DELTA / 3
    s, _ = _one_bond(
        lambda t: amp * s0 * dx * math.sin(2 * math.pi * t / period),
        lambda t: amp * s0 * dx * 2 * math.pi / period * math.cos(2 * math.pi * t / period),
    )
    w = s.rows.weight[0]
    forces, stretches = [], []
    for _ in range(400):
        s.step()
        s.commit()
        forces.append(s._f_int[0])
        stretches.append(s.u[2] / dx)
    hist = s.fracture_history()
    stretches, forces = np.array(stretches), np.array(forces)
    first = int(np.argmax(stretches > s0))
    assert np.all(hist["broken_bonds"][1 : first + 1] == 0) and np.all(hist["broken_bonds"][first + 1 :] == 1)
    assert np.all(forces[:first] > 0) and np.all(forces[first:] == 0.0)  # also in compression later
    assert stretches.min() < -s0  # it was compressed again: no healing, no contact force
    s_break = stretches[first]
    assert s.fracture_energies()["dissipated"] == pytest.approx(0.5 * w * dx * s_break**2, rel=1e-9)
    assert s.nominal_fracture_energy() == pytest.approx(0.5 * w * dx * s0**2, rel=1e-12)


def _plate(nx=10, ny=8, m=3, **kw):
    dx = DELTA / m
    x = cell_centred_grid((0.0, nx * dx), (0.0, ny * dx), dx)
    return x, dx, build_fracture_plate(x, dx, H, E, RHO, kw.pop("G0", G0), m, dt=kw.pop("dt", 1e-8), **kw)


def test_pmb_force_is_the_linear_plate_force_to_first_order():
    """At |u| = a dx the PMB force differs from the linearised plate's (bond_forces, t = c s) by O(a) relative:
    the difference shrinks tenfold when a does (second-order remainder)."""
    x, dx, s = _plate(G0=math.inf)
    bonds = find_bonds(x, dx, 3 * dx)
    c, V = micromodulus(E, H, 3 * dx), H * dx * dx
    rng = np.random.default_rng(7)
    shape = rng.standard_normal(x.size)
    diffs = []
    for a in (1e-5, 1e-6):
        u = a * dx * shape
        f_lin = bond_forces(u, bonds, V, linear_law(c), x.shape[0])
        f_pmb = s.pmb_force(u)
        diffs.append(np.max(np.abs(f_pmb - f_lin)) / np.max(np.abs(f_lin)))
    assert diffs[0] < 20 * 1e-5 and diffs[1] < 20 * 1e-6
    assert diffs[0] / diffs[1] == pytest.approx(10.0, rel=0.2)


@pytest.mark.parametrize("fraction", [0.25])
def test_energy_is_conserved_to_second_order_without_breaking(fraction):
    """Nonlinear PMB, nothing breaks (G0 = inf), strains ~1e-3: max |E - E0| / E0 over 1 us falls ~4x per halved dt."""
    x, dx, s = _plate(16, 16, G0=math.inf)
    r2 = np.sum((x - x.mean(axis=0)) ** 2, axis=1)
    v0 = np.zeros_like(x)
    v0[:, 0] = 5.0 * np.exp(-r2 / (2e-3) ** 2)  # m/s: strains about v / c_L = 1e-3
    errs = []
    for dt in (fraction * s.dt_critical, 0.5 * fraction * s.dt_critical):
        _, _, s = _plate(16, 16, G0=math.inf, dt=dt, v0=v0.ravel())
        e0 = s.energies()["total"]
        worst = 0.0
        for _ in range(int(round(1e-6 / dt))):
            s.step()
            s.commit()
            worst = max(worst, abs(s.energies()["total"] - e0))
        errs.append(worst / e0)
    assert errs[0] < 3e-3
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.25)


def test_lattice_critical_step_bounds_the_plate_and_spec_step_is_stable():
    """2 / omega_max of the infinite lattice (the solver's dt_critical) is at most the exact critical step of a
    finite free plate (its K's top eigenvalue: removing bonds lowers omega_max), and SPEC's steps (67 ns at
    m = 3, 54 ns at m = 4) are below it (1.16e-7 s; the Silling-Askari bound is 6.9e-8 s)."""
    for m, dt in ((3, 6.7e-8), (4, 5.4e-8)):
        dx = DELTA / m
        dtc = lattice_critical_time_step(E, RHO, H, dx, m)
        assert dt < dtc < 1.2e-7
        x = cell_centred_grid((0.0, 14 * dx), (0.0, 14 * dx), dx)
        k = stiffness_matrix(find_bonds(x, dx, m * dx), micromodulus(E, H, m * dx), H * dx * dx, x.shape[0])
        exact = critical_time_step(np.full(x.size, RHO * H * dx * dx), k, np.ones(x.size, dtype=bool))
        assert dtc <= exact < 1.05 * dtc


def _pull_apart(m: int, cols: int, increments: int) -> tuple[float, float]:
    """Energy dissipated (J) and its nominal count (w(s0) per broken bond, J) when the two rigid halves of a
    strip of ``cols`` columns are pulled apart across y = 0 in ``increments`` equal opening steps."""
    dx = DELTA / m
    hh = 2 * (m + 2) * dx
    x = cell_centred_grid((0.0, cols * dx), (-0.5 * hh, 0.5 * hh), dx)
    s = build_fracture_plate(x, dx, H, E, RHO, G0, m, dt=1e-9, dt_critical=1.0)
    st, f = s._st_c.copy(), np.empty(x.size)
    sign = np.where(x[:, 1] > 0, 0.5, -0.5)
    opening = 1.2 * s.pmb.s0 * (m + 1) ** 2 * dx  # every crossing bond is past s0 by then
    dissipated = 0.0
    for k in range(1, increments + 1):
        u = np.zeros_like(x)
        u[:, 1] = sign * opening * k / increments
        dissipated += s.pmb.evaluate(u.ravel(), st, st, f)[1]
    cross = (x[s.rows.i(), 1] > 0) != (x[s.rows.j, 1] > 0)
    assert np.array_equal((st & BROKEN) != 0, cross)  # exactly the bonds crossing the line broke
    return dissipated, float(np.sum(0.5 * s.rows.weight[cross] * s.rows.length[cross]) * s.pmb.s0**2)


@pytest.mark.parametrize("m", [3, 4])
def test_fracture_energy_of_a_straight_line(m):
    """Pull two rigid halves of a strip apart across y = 0 quasi-statically; the energy dissipated per unit
    length (the difference of two strip lengths, so that the ends cancel) is the lattice's line sum, G0 x 1.0342
    at m = 3 and G0 x 1.0210 at m = 4: +3.4 % and +2.1 % over G0, the discrete sum of beta |xi| |xi.n| with
    partial areas against the continuum integral (docs/fracture.md), not an error of the code. The opening's
    finite increments add an overshoot of first order in the increment: +1.8e-3 (m = 3), +2.1e-3 (m = 4) of G0
    with 4000 increments, 0.9e-3 with 8000 (measured), so the measured G/G0 is 1.036 and 1.023."""
    dx = DELTA / m
    length = 20 * dx
    (d1, n1), (d2, n2) = _pull_apart(m, 20, 4000), _pull_apart(m, 40, 4000)
    g = (d2 - d1) / length / H / G0
    g_nominal = (n2 - n1) / length / H / G0
    ratio = lattice_fracture_ratio(m)
    assert ratio == pytest.approx({3: 1.0342, 4: 1.0210}[m], abs=1e-4)
    assert g_nominal == pytest.approx(ratio, rel=1e-9)
    assert 0.0 < g - ratio < 2.5e-3


def test_continuum_line_integral_is_g0():
    """The lattice ratio tends to 1 as m grows (the continuum integral gives G0 exactly)."""
    assert lattice_fracture_ratio(20) == pytest.approx(1.0, abs=5e-3)
    assert lattice_fracture_ratio(40) == pytest.approx(1.0, abs=2e-3)


def test_prenotch_breaks_the_crossing_bonds_and_damage_is_the_geometry_s():
    """Notch on y = 0 from the left edge to x = 0 of a cell-centred grid: broken = bonds with ends on either side
    whose crossing point has x <= 0; a node k rows above the notch, away from its tip and the edges, has
    phi = sum of beta over offsets reaching k or more rows down / sum of beta (partial-area weights)."""
    m = 3
    dx = DELTA / m
    x = cell_centred_grid((-0.01, 0.01), (-0.004, 0.004), dx)
    s = build_fracture_plate(x, dx, H, E, RHO, G0, m, notches=[((-0.01, 0.0), (0.0, 0.0))], dt=1e-9, dt_critical=1.0)
    i, j = s.rows.i(), s.rows.j
    yi, yj = x[i, 1], x[j, 1]
    across = (yi > 0) != (yj > 0)
    x_cross = x[i, 0] + (0.0 - yi) / np.where(across, yj - yi, 1.0) * (x[j, 0] - x[i, 0])
    want = across & (x_cross <= 1e-12)
    assert np.array_equal(s.broken(), want) and s.notched == int(want.sum())
    assert np.array_equal(s.notched_mask, want) and not s.notched_mask.flags.writeable
    phi = s.damage()
    off, beta = neighbour_offsets(m)
    for k in (1, 2, 3, 4):
        node = int(np.argmin(np.hypot(x[:, 0] + 0.005, x[:, 1] - (k - 0.5) * dx)))
        expect = np.sum(beta[off[:, 1] <= -k]) / np.sum(beta)
        assert phi[node] == pytest.approx(expect, abs=1e-14)
    assert np.all(phi[x[:, 0] > DELTA + dx] == 0.0)  # ahead of the tip nothing is cut


def test_notch_rules_at_end_points_and_along_the_segment():
    """A bond through a notch end point is cut; a bond with a node on the notch line or running along it is not."""
    x = np.array([[-1.0, 1.0], [1.0, -1.0], [0.0, 0.0], [0.5, 1.0], [2.0, 0.0], [3.0, 0.0], [4.0, 1.0], [4.0, -1.0]])
    i = np.array([0, 2, 4, 6])
    j = np.array([1, 3, 5, 7])
    seg = [((0.0, 0.0), (3.5, 0.0))]
    cut = crossing_bonds(x, i, j, seg)
    # (0,1) passes through the end point (0, 0): cut; (2,3) starts on the line: not; (4,5) runs along it: not;
    # (6,7) crosses y = 0 at x = 4, beyond the segment: not
    assert cut.tolist() == [True, False, False, False]


def test_damage_of_a_node_without_bonds_is_zero():
    phi = damage(np.array([0]), np.array([1]), np.array([1.0]), np.array([True]), 3)
    assert phi.tolist() == [1.0, 1.0, 0.0]


def test_energy_balance_with_breaking():
    """A notched plate under a 2 MPa step traction: work of the tractions = kinetic + strain + the nominal
    fracture energy (w(s0) per broken bond) to 1e-3; the energy stored at the breaking step overshoots it
    (first order in dt: the stretch grows by a fraction of s0 in the step a bond breaks)."""
    r = run_branching(3, size=(0.02, 0.008), t_end=1.2e-5, sample_every=1e-6)
    assert r.broken_bonds > 100
    balance = (r.kinetic + r.strain + r.nominal) / r.work
    assert balance == pytest.approx(1.0, abs=1e-3)
    assert r.dissipated > r.nominal


def test_reduced_crack_branching_run():
    """The benchmark on a 40 x 16 mm plate (same delta, grid, load; 0.14 of the nodes), 16 us: the crack
    starts from the notch tip after the stress wave's arrival, runs along y = 0 slower than c_R, and the
    plate stays symmetric about y = 0 to round-off in the damage pattern's extent."""
    r = run_branching(3, size=(0.04, 0.016), t_end=1.6e-5, sample_every=5e-7)
    assert 2e-6 < r.initiation_time < 8e-6
    assert np.nanmax(r.tip) > 0.004
    assert 0.15 * RAYLEIGH_SPEED < r.tip_speed < 0.7 * RAYLEIGH_SPEED
    hot = r.phi > 0.35
    assert np.max(np.abs(r.x[hot, 1])) < 0.008 - DELTA  # nothing in the no-fail rows


@pytest.mark.slow
def test_full_crack_branching_run_m3():
    """SPEC's plate at m = 3 to 43 us (about 5-15 s): the numbers of docs/fracture.md section 7."""
    r = run_branching(3)
    assert r.initiation_time == pytest.approx(6.365e-6, abs=1e-9)
    assert r.broken_bonds == 8304 and r.branched
    assert r.branching_time == pytest.approx(21.57e-6, abs=0.1e-6)
    assert 0.38 < r.tip_speed / RAYLEIGH_SPEED < 0.40
    assert r.branch_x == pytest.approx(0.0148, abs=5e-4) and 20 < r.half_angle_deg < 26
    assert (r.kinetic + r.strain + r.nominal) / r.work == pytest.approx(1.0, abs=1.5e-3)
