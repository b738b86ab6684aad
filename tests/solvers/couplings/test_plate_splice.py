"""Splice on plates (solvers/couplings/plate_splice.py): patch test, mass, spectrum, energy.

Small plates of SPEC "2D" (x = 0 fixed, x_I in the middle; docs/splice.md, section "Plates").
"""

import math

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from plate_coupling_cases import (
    DT,
    energy_balance,
    invariant_drifts,
    reduced_crack,
    resumed_and_uninterrupted,
    small,
)

from pdfe.reproduction.schwarz_spectra import discrete_growth_rate, growth_rate
from pdfe.solvers.couplings.plate_splice import assemble
from pdfe.solvers.couplings.plate_splice_fracture import assemble_fracture
from pdfe.solvers.integrators.central_difference import CentralDifferenceSolver
from pdfe.solvers.plate.pmb import NO_FAIL
from pdfe.solvers.registry import build_solver


def _free(m):
    f = np.ones(m.mass.size, bool)
    f[m.fixed_dofs] = False
    return f


@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_patch_test_exact_for_the_paper_form(dx_fe):
    """u = (eps x, gamma x), periodic in y, standard micromodulus (PD 3 % stiffer than FE in C11): every PD row
    is the full-PD row with the virtual points' u = N u_FE (exact for linear fields), every FE row the FE
    mesh's plus the strip's (Q4 reproduces linear fields), so K u_lin = 0 on every free dof away from the PD
    part's driven end to 1e-11 of E h eps dx, and the static solve gives u_lin back to 1e-10 eps Lx.
    Symmetric form: the bonds' reactions on the FE nodes within delta of x_P are ghost forces (0.50 E h eps dx at FE
    1 mm, 0.66 at 2 mm; the bar's 0.45 EA eps)."""
    eps, gam = 1e-3, 4e-4
    case = small(f"fe.dx={dx_fe}")
    m = assemble(case)
    x = m.x
    u_lin = np.column_stack([eps * x[:, 0], gam * x[:, 0]]).ravel()
    scale = 1e9 * 1e-3 * eps * 1e-3  # E h eps dx: a node's force scale under strain eps (N)
    inner = (x[:, 0] > 1e-9) & (x[:, 0] < 0.04 - 1.5 * case.delta)
    r = (m.stiffness @ u_lin).reshape(-1, 2)
    assert np.abs(r[inner]).max() < 1e-10 * scale
    pres = np.isclose(x[:, 0], 0.0) | (x[:, 0] >= 0.04 - case.delta - 0.5 * case.pd.dx - 1e-9)
    p = np.repeat(pres, 2)
    u = u_lin.copy()
    K = m.stiffness.tocsr()
    u[~p] = spla.spsolve(K[~p][:, ~p].tocsc(), -K[~p][:, p] @ u_lin[p])
    assert np.abs(u - u_lin).max() < 1e-10 * eps * 0.04
    rs = (assemble(case, "symmetric").stiffness @ u_lin).reshape(-1, 2)
    ghost = np.abs(rs[inner]).max() / scale
    assert 0.1 < ghost < 1.0
    assert np.abs(rs[inner & (x[:, 0] < m.x_P - 2 * case.delta)]).max() < 1e-12 * scale


def test_mass_tiles_the_plate_and_pd_rows_are_full_pd_rows():
    """Total mass rho h Ly (Lx + dx/2) (FE tributaries up to x_b = x_P - dx/2, PD cells beyond; the full-PD
    plate has the same beyond its fixed column) to 1e-12; at matching grids a PD row away from the driven end
    equals the full-PD plate's row on the same nodes (FE nodes standing in for the virtual points)."""
    case = small()
    m = assemble(case)
    assert abs(m.mass[0::2].sum() / (7800 * 1e-3 * 0.02 * (0.04 + 0.5e-3)) - 1) < 1e-12
    pd = build_solver("pd", case)
    from pdfe.solvers.matching import match_nodes

    xs = m.x
    ia, ib = match_nodes(xs, pd.x, 1e-9)  # every splice node has a PD-reference twin at matching grids
    assert ia.size == xs.shape[0]
    rows = np.flatnonzero((xs[ia, 0] >= m.x_P - 1e-9) & (xs[ia, 0] < 0.03))
    dofs_s = np.concatenate([2 * ia[rows], 2 * ia[rows] + 1])
    dofs_p = np.concatenate([2 * ib[rows], 2 * ib[rows] + 1])
    perm = np.concatenate([2 * ib, 2 * ib + 1])
    cols_s = np.concatenate([2 * ia, 2 * ia + 1])
    Ks = m.stiffness[dofs_s][:, cols_s].toarray()
    Kp = pd.stiffness.tocsr()[dofs_p][:, perm].toarray()
    assert np.abs(Ks - Kp).max() <= 1e-12 * np.abs(Kp).max()


@pytest.mark.parametrize(
    "dx_fe,periodic,rate",
    [(1e-3, False, 392.3), (1e-3, True, 0.0), (2e-3, False, 1262.6), (2e-3, True, 427.6)],
)
def test_spectrum_of_the_paper_form_has_growing_pairs(dx_fe, periodic, rate):
    """0.024 x 0.01 plate, x_I = 0.012 m. The paper's (non-symmetric) splice is, at matching grids, the row-wise
    Dirichlet junction with PD owning x_I in one operator (PD rows read FE's u, FE rows read PD's through the
    strip), and it has its complex pairs: max |Im sqrt(lambda)| = 392 1/s with free edges (none periodic),
    1,263 / 428 1/s with FE 2 mm. The symmetric form's spectrum is real (K symmetric, M^-1 K positive)."""
    case = small(f"fe.dx={dx_fe}", periodic=periodic, Lx=0.024, Ly=0.01, x_I=0.012)
    m = assemble(case)
    i = np.flatnonzero(_free(m))
    lam = np.linalg.eigvals(m.stiffness[i][:, i].toarray() / m.mass[i, None])
    assert growth_rate(lam) == pytest.approx(rate, rel=2e-3, abs=1.0)
    assert discrete_growth_rate(lam, DT) == pytest.approx(rate, rel=0.03, abs=1.0)
    ms = assemble(case, "symmetric")
    k = ms.stiffness[i][:, i].toarray()
    assert np.abs(k - k.T).max() <= 1e-15 * np.abs(k).max()
    s = 1 / np.sqrt(ms.mass[i])
    assert np.linalg.eigvalsh(k * s[:, None] * s[None, :]).min() > 0


def test_time_domain_growth_matches_the_spectrum():
    """From a random 1e-9 m start the paper's form grows at the discrete rate of its spectrum (0.024 x 0.01
    plate, FE 2 mm: 1,277 1/s at dt = 1e-6 s; fit of log sqrt(E) over 4-8 ms within 3 %)."""
    case = small("fe.dx=2e-3", periodic=False, Lx=0.024, Ly=0.01, x_I=0.012)
    m = assemble(case)
    rng = np.random.default_rng(0)
    s = CentralDifferenceSolver(
        kind="pd",
        name="splice",
        x=m.x,
        mass=m.mass,
        stiffness=m.stiffness,
        dt=DT,
        fixed=m.fixed_dofs,
        u0=1e-9 * rng.standard_normal(m.mass.size),
        dt_critical=math.inf,
    )
    ts, ln = [], []
    for n in range(8000):
        s.step()
        s.commit()
        if n >= 4000 and n % 100 == 0:
            u, v = s.fields()["u"].reshape(-1), s.fields()["v"].reshape(-1)
            ts.append(n * DT)
            ln.append(0.5 * math.log(float(u @ (m.stiffness @ u) + v @ (m.mass * v))))
    assert np.polyfit(ts, ln, 1)[0] == pytest.approx(1276.8, rel=0.03)


@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_symmetric_form_conserves_energy_over_100_transits(dx_fe):
    """Bump start in PD, free edges, 100 P transits: the symmetric splice's velocity-Verlet invariant is constant
    to 1e-12 (K symmetric); the paper's form is not energy-conserving (the spectrum above)."""
    hdev, _ = invariant_drifts(assemble(small(f"fe.dx={dx_fe}", periodic=False), "symmetric"), "splice")
    assert hdev < 1e-12


def test_refusals_name_the_field():
    with pytest.raises(ValueError, match=r"splice: coupling.x_interface = 0.003 m leaves no room"):
        assemble(small("coupling.x_interface=0.003"))
    with pytest.raises(ValueError, match=r"splice.variant"):
        small("splice.variant=both")


# -- breaking bonds (material.G0): solvers/couplings/plate_splice_fracture.py -----------------------------------------
def test_breaking_splice_refuses_the_nonsymmetric_form():
    with pytest.raises(ValueError, match=r"splice.variant = 'nonsymmetric' with material.G0.*valid: 'symmetric'"):
        build_solver("splice", reduced_crack("splice.variant=nonsymmetric"))
    with pytest.raises(ValueError, match=r"coupling.x_interface_right = 0.01 m .* method schwarz only"):
        build_solver("splice", reduced_crack("coupling.x_interface_right=0.01"))


def test_breaking_splice_resumes_bitwise_closes_the_energy_balance_and_keeps_virtual_bonds_intact():
    """export_state at step 40 (the crack running), import_state into a fresh solver: 40 more steps bitwise equal.
    Step tractions: work = kinetic + strain (bonds, FE) + nominal fracture energy to 1e-3 (measured -3e-6 after 120
    steps). Every bond to a virtual point (the FE field) is no-fail and none breaks."""
    a, b = resumed_and_uninterrupted("splice")
    assert np.array_equal(a.fields()["u"], b.fields()["u"]) and np.array_equal(a.broken(), b.broken())
    assert a.fracture_energies()["broken_bonds"] > 100
    assert energy_balance(a) == pytest.approx(1.0, abs=1e-3)
    m = assemble_fracture(reduced_crack())
    virtual = m.bonds.i < m.n_virtual
    assert np.all(m.states[virtual] & NO_FAIL)
    assert not np.any(a.broken() & ~a._notch & virtual)
