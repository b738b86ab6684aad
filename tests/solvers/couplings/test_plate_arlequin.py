"""Arlequin on plates (solvers/couplings/plate_arlequin.py): patch test, energy, spectrum, critical step.

Small plate of SPEC "2D": 0.04 x 0.02 m, x = 0 fixed, x_I = 0.02 m (docs/arlequin.md, section "Plates").
"""

import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from plate_coupling_cases import (
    DT,
    energy_balance,
    invariant_drifts,
    reduced_crack,
    resumed_and_uninterrupted,
    small,
)

from pdfe.reproduction.schwarz_spectra import growth_rate
from pdfe.solvers.couplings.plate_arlequin import assemble, critical_dt, free_dofs, mean_alpha
from pdfe.solvers.couplings.plate_arlequin_fracture import assemble_fracture
from pdfe.solvers.integrators.stability import UnstableTimeStepError
from pdfe.solvers.plate.pmb import NO_FAIL
from pdfe.solvers.registry import build_solver


def _static(model, u_lin, prescribed):
    """Solve K u = 0 on the free dofs with u = u_lin on ``prescribed`` (bool per dof)."""
    K = model.stiffness.tocsr()
    f = ~prescribed
    u = u_lin.copy()
    u[f] = spla.spsolve(K[f][:, f].tocsc(), -K[f][:, ~f] @ u_lin[~f])
    return u


@pytest.mark.parametrize("weight", ["linear", "cubic", "constant"])
@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_patch_test_uniform_strain(weight, dx_fe):
    """u = (eps x, gamma x), periodic in y, PD calibrated isotropic (its long-wave tensor is FE's).

    * K u_lin = 0 to 1e-9 of the bond scale on every free dof outside the blend (FE left of x_lo, PD right
      of x_hi + delta);
    * the static solve (x = 0 fixed, u_lin on the PD nodes within delta + dx/2 of Lx) at kappa = 1e6 N/m (the
      default) keeps |u - u_lin| below 1.5e-2 eps Lx (measured 4.8e-3 linear, 6.8e-3 cubic, 8.7e-3 constant at
      FE 1 mm) and the FE strain left of the overlap within 2.5 % of eps (0.9 %, 0.9 %, 1.9 %); at 1e8 N/m within
      1.5 % (0.27 %, 0.18 %, 1.1 %): not zero, the PD part's ghost forces (its horizon truncated at x_lo, bonds
      across the kinks of alpha) soften the overlap, as on the bar (docs/arlequin.md);
    * inside the overlap each weighted model alone is out of balance (the load passes by the penalty
      forces kappa z), so the constraint violation z = u_PD - N u_FE falls like 1/kappa: 50x or more per 100x.
    """
    eps, gam = 1e-3, 4e-4
    case = small(
        f"fe.dx={dx_fe}", f"arlequin.weight={weight}", "pd.calibration=isotropic", "arlequin.overlap_elements=4"
    )
    m = assemble(case)
    x = m.x
    u_lin = np.column_stack([eps * x[:, 0], gam * x[:, 0]]).ravel()
    r = (m.stiffness @ u_lin).reshape(-1, 2)
    fe = np.arange(x.shape[0]) < m.n_fe
    outside = (fe & (x[:, 0] < m.x_lo - dx_fe - 1e-9) & (x[:, 0] > 1e-9)) | (
        ~fe & (x[:, 0] > m.x_hi + case.delta + 1e-9) & (x[:, 0] < 0.04 - 2 * case.delta)
    )
    scale = 1e9 * 1e-3 * eps * 1e-3  # E h eps dx: a node's force scale under strain eps (N)
    assert np.abs(r[outside]).max() < 1e-9 * scale
    pres = np.zeros(x.shape[0], bool)
    pres[: m.n_fe] = np.isclose(x[: m.n_fe, 0], 0.0)
    pres[m.n_fe :] = x[m.n_fe :, 0] >= 0.04 - case.delta - 0.5 * case.pd.dx - 1e-9
    z = {}
    for kappa, tol_u, tol_strain in ((1e6, 1.5e-2, 2.5e-2), (1e8, None, 1.5e-2)):
        model = assemble(case, kappa_node=kappa)
        u = _static(model, u_lin, np.repeat(pres, 2))
        uu = u.reshape(-1, 2)
        if tol_u is not None:
            assert np.abs(u - u_lin).max() < tol_u * eps * 0.04
        left = fe & (x[:, 0] < m.x_lo - 1e-9)
        strain = np.polyfit(x[left, 0], uu[left, 0], 1)[0]
        assert abs(strain / eps - 1) < tol_strain
        upd = uu[m.n_fe :][model.coupled].ravel()
        z[kappa] = np.abs(upd - model.N @ u[: 2 * m.n_fe]).max()
    assert z[1e6] / z[1e8] > 50


def test_weights_partition_of_unity_and_total_mass():
    """Mass: FE's weighted masses plus PD's equal rho h Lx Ly plus the PD end cells' dx/2 (the full-PD plate's
    total, x = 0 column half-cell aside) to 1e-12; alpha means are exact (linear: 1/2 over the overlap)."""
    case = small("arlequin.mass_weight=alpha", periodic=True)
    m = assemble(case)
    rho, h, dx = 7800.0, 1e-3, 1e-3
    total = m.mass[0::2].sum()
    expect = rho * h * 0.02 * (0.04 + 0.5 * dx)  # FE [0, x_hi] + PD cells to Lx + dx/2, blended to a partition
    assert abs(total / expect - 1) < 1e-12
    assert abs(float(mean_alpha("linear", np.array([m.x_lo]), np.array([m.x_hi]), m.x_lo, m.x_hi)[0]) - 0.5) < 1e-14
    K = m.stiffness
    assert abs(K - K.T).max() <= 1e-15 * abs(K).max()
    # rigid translation: no force anywhere (zero row sums per component)
    u = np.tile([1.0, 0.0], m.x.shape[0])
    assert np.abs(K @ u).max() < 1e-9 * abs(K).max()


@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_spectrum_real_and_stable(dx_fe):
    """K symmetric, M^-1 K positive definite on the free dofs (0.04 x 0.02 plate, free edges): real
    frequencies, growth 0; the non-symmetric eigen-solver on the 0.02 x 0.01 plate leaves |Im sqrt(lambda)|
    < 1 1/s (round-off; the plain Dirichlet junction: 158 and 823 1/s)."""
    m = assemble(small(f"fe.dx={dx_fe}", periodic=False))
    idx = np.flatnonzero(free_dofs(m, None))
    s = 1 / np.sqrt(m.mass[idx])
    ks = sp.diags(s) @ m.stiffness[idx][:, idx] @ sp.diags(s)
    assert abs(ks - ks.T).max() <= 1e-12 * abs(ks).max()
    low = spla.eigsh(ks.tocsc(), k=1, sigma=-1.0, which="LM", return_eigenvectors=False)[0]
    top = spla.eigsh(ks, k=1, which="LA", return_eigenvectors=False, tol=1e-10)[0]
    assert low > 0
    assert 2 / math.sqrt(top) > DT
    ms = assemble(small(f"fe.dx={dx_fe}", periodic=False, Lx=0.024, Ly=0.01, x_I=0.012))
    i2 = np.flatnonzero(free_dofs(ms, None))
    lam_ns = np.linalg.eigvals(ms.stiffness[i2][:, i2].toarray() / ms.mass[i2, None])
    assert growth_rate(lam_ns) < 1.0


@pytest.mark.parametrize("dx_fe", [1e-3, 2e-3])
def test_energy_conserved_over_100_transits(dx_fe):
    """Bump start in PD, free edges, 100 P transits (10.5 ms): the velocity-Verlet invariant constant to
    1e-12 (round-off: K is symmetric), T + U within its O((w dt)^2) oscillation of 1 %, no drift."""
    hdev, edev = invariant_drifts(assemble(small(f"fe.dx={dx_fe}", periodic=False)), "arlequin")
    assert hdev < 1e-12
    assert edev < 0.01


def test_critical_step_and_kappa_refusal():
    """dt_crit falls like kappa^-1/2 once the penalty dominates; a kappa above the stable one is refused,
    naming the critical step and the largest stable kappa (5.6e6 N/m at dt = 1e-6 s, FE 1 mm)."""
    case = small()
    m = assemble(case)
    free = free_dofs(m, None)
    d0, d6, d8 = (critical_dt(m, free, k) for k in (0.0, 1e6, 1e8))
    assert d0 > d6 > d8
    assert d6 > DT
    assert 0.8 < d8 / critical_dt(m, free, 4e8) / 2 < 1.2  # ~ kappa^-1/2
    with pytest.raises(UnstableTimeStepError, match=r"time.dt = 1e-06 s exceeds .* largest stable arlequin.kappa"):
        build_solver("arlequin", small("arlequin.kappa=1e7"))


def test_refusals_name_the_field():
    with pytest.raises(ValueError, match=r"arlequin.overlap_elements = 30 .* no room"):
        assemble(small("arlequin.overlap_elements=30"))
    with pytest.raises(ValueError, match=r"arlequin.overlap_elements = 3 .* valid: x_interface in about"):
        build_solver("arlequin", reduced_crack("coupling.x_interface=-0.0195"))
    with pytest.raises(ValueError, match=r"coupling.x_interface_right = 0.01 m .* method schwarz only"):
        build_solver("arlequin", reduced_crack("coupling.x_interface_right=0.01"))
    assert sp.issparse(assemble(small()).N)


# -- breaking bonds (material.G0): solvers/couplings/plate_arlequin_fracture.py ---------------------------------------
def nofail_rows(model):
    """Bonds with an end in the no-fail rows within delta of the loaded edges (the case's pd.no_fail_edges)."""
    from pdfe.solvers.plate.fracture_case import no_fail_nodes

    xp = model.x[model.n_fe :]
    mask = np.zeros(xp.shape[0], dtype=bool)
    mask[no_fail_nodes(reduced_crack(), xp)] = True
    return mask[model.bonds.i] | mask[model.bonds.j]


def test_breaking_arlequin_refuses_an_unstable_kappa():
    """kappa 1e8 N/m puts the blend's critical step (51 ns) below dt = 67 ns: refused, naming the stable kappa."""
    with pytest.raises(UnstableTimeStepError, match=r"time.dt = 6.7e-08 s exceeds .* largest stable arlequin.kappa"):
        build_solver("arlequin", reduced_crack("arlequin.kappa=1e8"))


def test_breaking_arlequin_resumes_bitwise_closes_the_energy_balance_and_keeps_the_band_intact():
    """export_state at step 40 (the crack running), import_state into a fresh solver: 40 more steps bitwise equal.
    Step tractions: work = kinetic + strain (bonds, FE, penalty) + nominal fracture energy to 1e-3 (measured -2.3e-4
    after 120 steps; full PD +5e-5). Every bond of weight < 1 (the band's) is no-fail and none breaks."""
    a, b = resumed_and_uninterrupted("arlequin")
    assert np.array_equal(a.fields()["u"], b.fields()["u"]) and np.array_equal(a.broken(), b.broken())
    assert a.fracture_energies()["broken_bonds"] > 100
    assert energy_balance(a) == pytest.approx(1.0, abs=1e-3)
    model = assemble_fracture(reduced_crack())
    band = model.bonds.g < 1.0
    assert np.all(model.states[band] & NO_FAIL) and np.all(model.states[~band & ~nofail_rows(model)] & NO_FAIL == 0)
    assert not np.any(a.broken() & ~a._notch & band)
