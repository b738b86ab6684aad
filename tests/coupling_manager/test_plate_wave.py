"""SPEC plate_wave (plane pulse through a straight interface): R and T of the Dirichlet and the graded junction.

The case runs through ``pdfe.run`` (``cases/plate_wave.toml``, solver objects in process). The pulse is plane
and the plate periodic in y, so the solution does not depend on y: the tests use a 0.01 m period (10 rows) in
place of 0.1 m (tests/coupling_manager/test_plate_runs.py shows through ``pdfe.run`` that the period does not change
R). Only the plain junction on non-matching grids, which the case does not offer, runs through the stand-alone
copy in :mod:`pdfe.reproduction.plate_experiments`; on matching grids that copy is the case's Dirichlet junction.
"""

import functools

import pytest

from pdfe.cases import load_case
from pdfe.coupling_manager.api import run
from pdfe.reproduction.plate_experiments import PlateWave, coupled_plain, max_difference, reference_pd

DX = 1e-3
NARROW = ["geometry.Ly=0.01", "time.t_end=4.9e-4", "time.snapshot_times=[4.9e-4]"]


@functools.cache
def _metrics(*sets: str, method: str = "schwarz") -> dict:
    """The metrics of the narrow case with ``sets`` (one run per module for the same arguments: read only)."""
    r = run(load_case("plate_wave", NARROW + list(sets)), method=method, transport={"solvers": "inproc"}, quiet=True)
    assert r.status == "ok"
    return r.metrics


@functools.cache
def _reference_pd(calibration: str | None):
    """Full PD of the stand-alone copy on the narrow plate (nodes, u at t_R), once per module per calibration."""
    return reference_pd(PlateWave(Ly=0.01), DX, calibration=calibration)


def _R(*sets: str, method: str = "schwarz") -> float:
    return _metrics(*sets, method=method)["reflected_amplitude_R"]


@pytest.mark.parametrize(
    "dx_fe,calibration,lo,hi",
    [
        (1e-3, "none", 5.2e-8, 5.5e-8),
        (1e-3, "C11", 2.25e-8, 2.45e-8),  # 0.5 % and 0.2 % of the 1e-5 m pulse
        (2e-3, "none", 7.8e-8, 8.3e-8),
        (2e-3, "C11", 4.1e-8, 4.4e-8),
    ],
)
def test_dirichlet_junction_R(dx_fe, calibration, lo, hi):
    """Dirichlet bands (configurations 3-5), standard micromodulus: R = 5.35e-8 m (matching), 8.05e-8 m
    (FE 2 mm); C11-calibrated PD: 2.34e-8 and 4.25e-8 m."""
    R = _R("schwarz.junction=dirichlet", f"fe.dx={dx_fe}", f"pd.calibration={calibration}")
    assert lo < R < hi


def test_plain_junction_copy_is_the_dirichlet_junction_on_matching_grids():
    """The stand-alone plain junction (whose spectrum tests/solvers/couplings/test_plate_junction.py computes) gives
    the case's Dirichlet R at matching grids, to round-off (4e-9 relative: the two sum in other orders)."""
    case = PlateWave(Ly=0.01)
    for cal in (None, "C11"):
        xr, ur = _reference_pd(cal)
        xp, up = coupled_plain(case, DX, 1e-3, calibration=cal)[2:]
        R = max_difference(xp, up, xr, ur, DX, lambda p: p[:, 0] > case.x_I + case.m * DX + 1e-9)
        # the same runs as test_dirichlet_junction_R's on matching grids (fe.dx = 1e-3 is the case's)
        case_R = _R("schwarz.junction=dirichlet", f"fe.dx={1e-3}", f"pd.calibration={cal or 'none'}")
        assert R == pytest.approx(case_R, rel=1e-6)


def test_plain_junction_non_matching_R():
    """The plain junction of the copy (Gamma_2 = the FE column at x_I, Gamma_1 driven through the FE
    shape functions) on FE 2 mm: R = 1.92e-7 m, C11: 1.49e-7 m, twice and thrice the case's Dirichlet
    bands on the same grids."""
    case = PlateWave(Ly=0.01)
    for cal, lo, hi in ((None, 1.85e-7, 1.98e-7), ("C11", 1.42e-7, 1.56e-7)):
        xr, ur = _reference_pd(cal)
        xp, up = coupled_plain(case, DX, 2e-3, calibration=cal)[2:]
        R = max_difference(xp, up, xr, ur, DX, lambda p: p[:, 0] > case.x_I + case.m * DX + 1e-9)
        assert lo < R < hi, cal


def test_graded_junction_R():
    """Graded zone (method zone): R falls with the zone length; with the C11 calibration and l = 30 mm
    R = 9.2e-10 m (58x below the Dirichlet junction's 5.35e-8 m, 25x below the calibrated one);
    FE 2 mm: 9.4e-9 m. The partitioned graded junction (Schwarz, the default) gives the zone's R."""
    r = [_R(f"coupling.zone_length={length}", method="zone") for length in (0.0, 0.01, 0.03)]
    assert r[0] > r[1] > r[2] and 2.5e-8 < r[2] < 2.8e-8
    assert _R("coupling.zone_length=0.03") == pytest.approx(r[2], rel=1e-9)
    assert 8.5e-10 < _R("coupling.zone_length=0.03", "pd.calibration=C11", method="zone") < 1.0e-9
    assert 8.5e-9 < _R("coupling.zone_length=0.03", "pd.calibration=C11", "fe.dx=2e-3", method="zone") < 1.05e-8


def test_reference_difference_sets_T():
    """T is dominated by the FE/PD model difference: full FE and full PD differ by 3.86e-6 m (39 % of the
    pulse, PD 1.5 % fast and both dispersive at 7.6 cells per pulse width) where the coupled run's T is
    3.6e-6 m."""
    m = _metrics("schwarz.junction=dirichlet", f"fe.dx={1e-3}", "pd.calibration=none")  # test_dirichlet_junction_R's
    assert 3.7e-6 < m["references_difference"] < 4.0e-6
    assert abs(m["transmitted_error"] / m["references_difference"] - 1) < 0.1
