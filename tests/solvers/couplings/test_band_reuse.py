"""What a move of the PD band reuses (docs/adaptive.md, section 2, "What a move reuses"): the band's bonds, zone
weights and coarse meshes from pieces made once per plate are those built from scratch bit for bit, and a move's
critical step is taken from the last one's only when its strip is that strip translated (checked)."""

import numpy as np
import pytest
import skfem as fem
from test_fracture_junction import REDUCED

from pdfe.cases import load_case
from pdfe.solvers.couplings import fracture_junction as fj
from pdfe.solvers.plate.factory import fracture_junction
from pdfe.solvers.plate.fe import assemble, plane_stress_D
from pdfe.solvers.plate.fracture_case import plate_grid
from pdfe.solvers.plate.pd import find_bonds
from pdfe.solvers.plate.repartition import same_operator, strip_operator

REDUCED_DELTA = load_case("crack_branching", REDUCED).delta


def band(x_right: float):
    return load_case("crack_branching", REDUCED + [f"coupling.x_interface_right={x_right}"])


@pytest.mark.parametrize("x_right", [0.006, 0.0093])
def test_the_band_s_bonds_and_weights_are_those_found_on_the_band(x_right):
    c = band(x_right)
    lay = fj.fracture_layout(c)
    ny = lay.rows.size
    n0, n1 = lay.ia * ny, (lay.ib + 1) * ny
    xp = plate_grid(c)[n0:n1]
    own = find_bonds(xp, c.pd.dx, c.delta, None, c.pd.partial_areas)
    got = fj.band_bonds(c, n0, n1)
    for k in ("i", "j", "xi", "length", "beta"):
        assert np.array_equal(getattr(got, k), getattr(own, k)), k
    w = fj._bond_weights(lay.weights, xp, own, c.pd.dx)  # every bond's weight, evaluated
    weighted, index = fj.weighted_band_bonds(c, n0, n1, lay.weights, lay.x_I, lay.x_Ib)
    assert np.array_equal(weighted.g, w[w > 0]) and np.array_equal(weighted.i, own.i[w > 0])
    assert np.array_equal(fj.grid_bonds(c).j[index], own.j[w > 0] + n0)
    assert 0 < np.count_nonzero(w < 1) < own.n // 2  # the zones' bonds are few: the rest were not evaluated


def test_the_coarse_meshes_from_pieces_are_the_mesh_assembled_whole():
    c = band(0.0093)
    lay = fj.fracture_layout(c)
    m0 = fem.MeshQuad.init_tensor(lay.xs_c, lay.ys_c)
    p, t, _ = fj._split_coarse(c, m0.p, m0.t, lay)
    D = plane_stress_D(c.material.E, c.material.nu)
    K, mass, loads, p_r = fj._band_coarse(c, lay, p, t, D)
    mr = fem.MeshQuad.init_tensor(lay.xs_r, lay.ys_c)
    whole = fem.MeshQuad(np.hstack([p, mr.p]), np.hstack([t, mr.t + p.shape[1]]))
    Kw, Mw, basis = assemble(whole, c.material.E, c.material.rho, c.geometry.h, c.material.nu, D)
    assert np.array_equal(p_r, mr.p)
    assert abs(K - Kw).max() == 0.0 and np.array_equal(mass, np.asarray(Mw.sum(axis=1)).ravel())
    for a, b in zip(loads, fj._facet_loads(c, whole, basis), strict=True):
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b))


def test_a_strip_moved_by_whole_fe_elements_is_a_translate_half_an_element_is_not(monkeypatch):
    """Two strips one apart by whole FE elements are one operator (their critical steps agree to 1e-12), a half
    element apart not; moved_critical_step then takes the last strip's value without an eigenvalue solve."""
    from pdfe.solvers.integrators import dt_cache
    from pdfe.solvers.integrators.stability import critical_time_step
    from pdfe.solvers.plate import repartition as rp

    d, dxf = REDUCED_DELTA, band(0.006).fe.dx
    strips = {}
    for shift in (0.0, 2 * dxf, 0.5 * dxf):
        j = fracture_junction(band(0.006 + shift))
        strips[shift] = strip_operator(j, j.x_b, 4 * d)
    assert same_operator(strips[0.0], strips[2 * dxf])
    assert not same_operator(strips[0.0], strips[0.5 * dxf])
    dts = [critical_time_step(m, k, np.ones(m.size, dtype=bool)) for m, k in (strips[0.0], strips[2 * dxf])]
    assert dts[1] == pytest.approx(dts[0], rel=1e-12)
    solves = []
    real = dt_cache.critical_time_step_cached

    def counted(*a):
        solves.append(1)
        return real(*a)

    monkeypatch.setattr(dt_cache, "critical_time_step_cached", counted)
    monkeypatch.setattr(rp, "_STRIPS", {})
    monkeypatch.setattr(rp, "_MOVED_DT", {})
    c0, c1, c2 = band(0.006), band(0.006 + 2 * dxf), band(0.006 + 4 * dxf)
    first = rp.moved_critical_step(1.0, c0, c1)
    assert len(solves) == 1
    assert rp.moved_critical_step(1.0, c1, c2) == first and len(solves) == 1  # a translate: no solve
    rp.moved_critical_step(1.0, c2, band(0.006 + 4.5 * dxf))
    assert len(solves) == 2  # half an element further: solved
