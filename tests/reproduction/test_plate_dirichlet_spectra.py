"""The Dirichlet junction's growth in the layout ``schwarz.junction = "dirichlet"`` runs (FE owns x_I):
the dense operator's rate, and the product's two solvers stepped from a random start grow at it.

Reduced plate 0.02 x 0.01 m, free edges, PD 1 mm, FE 2 mm (280 free dofs); docs/plate.md section 4 has
the 0.04 x 0.02 m plates (bench/plate_study.py --dirichlet-spectra).
"""

from __future__ import annotations

import numpy as np
import pytest

from pdfe.reproduction.plate_dirichlet_spectra import _free, dirichlet_growth, small_plate_case
from pdfe.solvers.plate.factory import build_fe_plate_solver, build_pd_plate_solver


@pytest.fixture(scope="module")
def case():
    return small_plate_case(2e-3, False, Lx=0.02, Ly=0.01)


@pytest.fixture(scope="module")
def growth(case):
    """The reduced plate's :func:`dirichlet_growth` at the case's step (one dense eigen-solve for the module)."""
    return dirichlet_growth(case, dt=case.time.dt)


def test_reduced_plate_rate(growth):
    g = growth
    assert g["dofs"] == 280
    assert g["growth"] == pytest.approx(4510.3, rel=1e-3)  # measured 4510.31 1/s
    assert g["growth"] < g["growth_dt"] < 1.02 * g["growth"]  # central differences at 1e-6 s: +1.3 %


def test_product_solvers_grow_at_the_operator_rate(case, growth):
    """Jacobi exchange of the product's Schwarz solvers (maps as the handshake builds them: on nested grids,
    Gamma_2 takes PD's values at its nodes, Gamma_1 the FE shape functions), fit of log sqrt(u.M u + dt^2 v.M v)."""
    from pdfe.coupling_manager.mapping import tensor_interpolation

    fe, pd = build_fe_plate_solver(case, "schwarz"), build_pd_plate_solver(case, "schwarz")
    dt = case.time.dt
    rng = np.random.default_rng(3)
    frees = [_free(fe), _free(pd)]
    for s, f in zip((fe, pd), frees, strict=True):
        s._init_state(np.where(f, 1e-9 * rng.standard_normal(f.size), 0.0), None)  # random start, consistent a

    def coords(s, layer):
        return s.x[np.asarray(s.layer_info[layer].nodes)]

    w_fe = tensor_interpolation(coords(pd, "to_fe"), coords(fe, "gamma2"), tol=1e-9)
    w_pd = tensor_interpolation(coords(fe, "to_pd"), coords(pd, "gamma1"), tol=1e-9)
    norms = []
    for _ in range(2400):
        fe.predict()
        pd.predict()
        fe.set_interface("gamma2", w_fe @ pd.trial_values("to_fe"))
        pd.set_interface("gamma1", w_pd @ fe.trial_values("to_pd"))
        for s in (fe, pd):
            s.interior()
            s.correct()
            s.commit()
        fields = [{k: v.reshape(-1) for k, v in s.fields().items()} for s in (fe, pd)]
        norms.append(
            sum(
                float(np.sum(s.mass[f] * (q["u"][f] ** 2 + (dt * q["v"][f]) ** 2)))
                for s, f, q in zip((fe, pd), frees, fields, strict=True)
            )
        )
    t = dt * np.arange(1, 2401)
    slope = np.polyfit(t[1200:], 0.5 * np.log(norms[1200:]), 1)[0]
    assert slope == pytest.approx(growth["growth_dt"], rel=0.02)


def test_band_widths_do_not_change_the_rate(growth):
    """Configuration 0 with gamma1 = delta, gamma2 = dx (n1 = 3, n2 = 1) against the default configuration 5
    (2 delta bands): a wider band only copies more of the other side's free nodes."""
    narrow = small_plate_case(
        2e-3, False, Lx=0.02, Ly=0.01, **{"schwarz.config_case": 0, "schwarz.gamma1": "delta", "schwarz.gamma2": "dx"}
    )
    assert dirichlet_growth(narrow)["growth"] == pytest.approx(growth["growth"], rel=1e-9)
