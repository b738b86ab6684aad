"""The FE part of the breaking Arlequin and Splice plates (solvers/couplings/notched_fe.py): the notch split, the
shape functions at points beside it, the edge tractions and the masses (docs/fracture.md, section 10)."""

import numpy as np
import pytest
from plate_coupling_cases import reduced_crack

from pdfe.solvers.couplings.notched_fe import notched_fe
from pdfe.solvers.plate.fracture_case import plate_grid


def test_interpolation_reproduces_linear_fields_and_reads_the_copy_on_its_side():
    """u linear in x, y (two components) is interpolated exactly at every PD cell centre of the FE part; a field that
    jumps across the notch (u_x = -1 below it and on the lower copies, +1 elsewhere) is read as +1 above it, -1
    below."""
    case = reduced_crack()
    fe = notched_fe(case, -0.01)
    assert fe.split.shape[0] == int(round((-0.01 + 0.02) / case.fe.dx)) + 1  # every notch node, the right edge's too
    pts = plate_grid(case)
    pts = pts[pts[:, 0] < -0.01]
    N = fe.interpolation(pts)
    u = np.column_stack([1e-3 * fe.x[:, 0] + 2e-4 * fe.x[:, 1], -5e-4 * fe.x[:, 0] + 3e-4 * fe.x[:, 1]]).ravel()
    want = np.column_stack([1e-3 * pts[:, 0] + 2e-4 * pts[:, 1], -5e-4 * pts[:, 0] + 3e-4 * pts[:, 1]]).ravel()
    assert np.abs(N @ u - want).max() < 1e-15
    jump = np.ones((fe.n, 2))
    jump[fe.x[:, 1] < 0, 0] = -1.0
    jump[fe.split[:, 1], 0] = -1.0  # the lower copies on y = 0
    ux = (N @ jump.ravel())[0::2]
    beside = np.abs(pts[:, 1]) < case.fe.dx
    assert np.abs(ux[beside & (pts[:, 1] > 0)] - 1.0).max() < 1e-15
    assert np.abs(ux[beside & (pts[:, 1] < 0)] + 1.0).max() < 1e-15


def test_tractions_masses_and_a_crack_off_the_rows():
    """The 4 MPa top and bottom tractions total sigma h (x_end - x0) per edge, and weighted by w(x) = x-ramp their
    integral; the lumped masses total rho h (x_end - x0) Ly; a crack off the FE rows is refused, named."""
    case = reduced_crack()
    g = case.geometry
    fe = notched_fe(case, -0.01)
    f, ramp = fe.traction_force(case)
    fy = f[1::2]
    length = -0.01 - g.x0
    assert ramp == 0.0 and np.abs(f[0::2]).max() == 0.0
    assert fy[fe.x[:, 1] > 0].sum() == pytest.approx(4e6 * g.h * length, rel=1e-13)
    assert fy[fe.x[:, 1] < 0].sum() == pytest.approx(-4e6 * g.h * length, rel=1e-13)
    fw, _ = fe.traction_force(case, weight=lambda x: (x - g.x0) / length)
    assert fw[1::2][fe.x[:, 1] > 0].sum() == pytest.approx(0.5 * 4e6 * g.h * length, rel=1e-12)
    assert fe.mass[0::2].sum() == pytest.approx(case.material.rho * g.h * length * g.Ly, rel=1e-13)
    with pytest.raises(ValueError, match=r"cracks\[0\] .* does not run along a row of its mesh"):
        notched_fe(reduced_crack("cracks=[{x0=-0.02,y0=1e-4,x1=0.0,y1=1e-4}]"), -0.01)
