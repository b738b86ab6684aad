"""Moving the right interface of a PD band (solvers/plate/repartition.py; docs/adaptive.md): FE hands its elements to
PD at run time. A forced move mid-run on a wave case (energy before and after, against a run that started with the
final partition and against full PD), FE's shape functions, broken bonds carried, and every refusal changing
nothing on either side."""

import numpy as np
import pytest
from crack_plates import REDUCED_CRACK

from pdfe.cases import load_case
from pdfe.coupling_manager.plate_coupling import coincident_pairs
from pdfe.protocols.transport.peer import exchange_steps, run_pair
from pdfe.solvers.couplings.fracture_junction import build_fracture_junction, fracture_sides
from pdfe.solvers.plate import repartition as rp
from pdfe.solvers.registry import build_solver

#: SPEC's plate reduced to 40 x 16 mm (as tests/solvers/couplings/test_fracture_junction.py), x_I = -10 mm
REDUCED = REDUCED_CRACK
#: the reduced plate (40 x 16 mm), elastic (G0 very large, no notch), the top edge pulled by a step traction: a
#: wave crosses the band [x_I, x_Ib] = [-10, 0] mm, whose right interface moves to 6 mm after N steps
WAVE = REDUCED + [
    "cracks=[]",
    "material.G0=1e12",
    "coupling.x_interface_right=0.0",
    "loading.tractions=[{edge='top',sigma=4e6}]",
]
N = 150


def wave(*extra):
    return load_case("crack_branching", WAVE + list(extra))


def maps(fe, pd):
    fi, pi = fe.describe(), pd.describe()
    return (
        coincident_pairs(pi.layer_x("zone_force"), fi.layer_x("zone_force_in"), 1e-9),
        coincident_pairs(fi.layer_x("zone_force"), pi.layer_x("zone_force_in"), 1e-9),
    )


def run(fe, pd, first, n):
    w_fe, w_pd = maps(fe, pd)
    run_pair(
        exchange_steps(fe, "zone_force", "zone_force_in", w_fe, first, n),
        exchange_steps(pd, "zone_force", "zone_force_in", w_pd, first, n),
    )


def invariant(fe, pd, case):
    """Velocity Verlet's invariant K + U - W - dt^2/8 a.M a of the pair (J) and its energy K + U (J)."""
    dt, h = case.time.dt, 0.0
    for s, part in zip((fe, pd), fracture_sides(build_fracture_junction(case))):
        a = s.fields()["a"].ravel()
        h += s.energies()["total"] - s.load.force @ s.u - dt * dt / 8 * a @ (part.kinetic_mass * a)
    return h, fe.energies()["total"] + pd.energies()["total"]


def move(fe, pd, case, x_right):
    tr = rp.offer(fe, case, x_right)
    pd2, case2 = rp.accept(pd, case, tr)
    fe2, _ = rp.commit(fe, case, tr)
    rp.settle(fe2, pd2, *maps(fe2, pd2))
    return fe2, pd2, case2, tr


@pytest.fixture(scope="module")
def moved():
    c = wave()
    fe, pd = build_solver("fe", c, "schwarz"), build_solver("pd", c, "schwarz")
    run(fe, pd, 0, N)
    before = invariant(fe, pd, c)
    fe2, pd2, c2, tr = move(fe, pd, c, 0.006)
    after = invariant(fe2, pd2, c2)
    run(fe2, pd2, N, N)
    later = invariant(fe2, pd2, c2)
    return dict(case=c, case2=c2, fe=fe, pd=pd, fe2=fe2, pd2=pd2, tr=tr, before=before, after=after, later=later)


def test_a_forced_move_keeps_the_energy(moved):
    """The move changes velocity Verlet's invariant by 7.3e-5 of the energy (the new discretisation of the
    transferred field: FE's lumped mass and strain against the lattice's); afterwards the new pair conserves it
    to 1.2e-9 of the energy over N steps, as a pair that never moved."""
    (h0, e0), (h1, e1), (h2, e2) = moved["before"], moved["after"], moved["later"]
    assert e0 > 0 and e1 == pytest.approx(e0, rel=1e-3)
    assert abs(h1 - h0) / e0 < 2e-4
    assert abs(h2 - h1) / e2 < 1e-8
    # the band grew: PD took the elements, FE lost them
    assert moved["pd2"].x.shape[0] > moved["pd"].x.shape[0] and moved["fe2"].x.shape[0] < moved["fe"].x.shape[0]
    assert moved["case2"].coupling.x_interface_right == 0.006 and moved["pd2"].step_index == 2 * N


def test_after_a_move_the_run_is_one_that_started_with_the_final_band(moved):
    """2 N steps after the start: the moved run differs from one that started with the final band by 2.2e-8 m (of
    2.1e-5 m), less than that run differs from full PD (6.3e-8 m: the junction's own reflection), in the band and
    in FE alike (FE: 2.4e-8 m)."""
    c2 = moved["case2"]
    fe_r, pd_r = build_solver("fe", c2, "schwarz"), build_solver("pd", c2, "schwarz")
    run(fe_r, pd_r, 0, 2 * N)
    full = build_solver("pd", c2, "reference")
    for _ in range(2 * N):
        full.step()
        full.commit()
    pos = {tuple(p): k for k, p in enumerate(np.round(full.x / c2.pd.dx, 6).tolist())}
    idx = np.array([pos.get(tuple(p), -1) for p in np.round(pd_r.x / c2.pd.dx, 6).tolist()])
    ok = idx >= 0
    u_full = full.u.reshape(-1, 2)[idx[ok]]
    u_ref, u_moved = pd_r.u.reshape(-1, 2)[ok], moved["pd2"].u.reshape(-1, 2)[ok]
    moved_err = np.abs(u_moved - u_ref).max()
    junction_err = np.abs(u_ref - u_full).max()
    assert np.abs(u_ref).max() > 1e-5 and 0 < moved_err < junction_err
    assert np.abs(moved["fe2"].u - fe_r.u).max() < junction_err


def test_new_points_take_fe_shape_functions():
    """A linear field in FE is reproduced exactly at every new PD point and at FE's new column (bilinear shape
    functions); the nodes both had keep their values bitwise."""
    c = wave()
    fe, pd = build_solver("fe", c, "schwarz"), build_solver("pd", c, "schwarz")
    A = np.array([[1e-4, 2e-5], [-3e-5, 5e-5]])
    for s in (fe, pd):
        st = s.export_state()
        st["u"] = (s.x @ A.T).ravel()
        st["v"] = 1e3 * st["u"]
        s.import_state(st)
    tr = rp.offer(fe, c, 0.006)
    pd2, _ = rp.accept(pd, c, tr)
    fe2, _ = rp.commit(fe, c, tr)
    for s in (pd2, fe2):
        assert np.allclose(s.u.reshape(-1, 2), s.x @ A.T, rtol=0, atol=1e-18)
        assert np.allclose(s.fields()["v"], 1e3 * (s.x @ A.T), rtol=0, atol=1e-15)
    old = {tuple(p): k for k, p in enumerate(np.round(pd.x / 1e-9).astype(np.int64).tolist())}
    idx = np.array([old.get(tuple(p), -1) for p in np.round(pd2.x / 1e-9).astype(np.int64).tolist()])
    kept = (idx >= 0) & (pd2.x[:, 0] < 0.0)
    assert kept.sum() > 1000
    assert np.array_equal(pd2.u.reshape(-1, 2)[kept], pd.u.reshape(-1, 2)[idx[kept]])


def test_split_nodes_keep_their_own_copies():
    """On the notched plate the coarse nodes on the notch are listed twice (the lower copy first) in FE and on PD's
    shared column: a field that jumps across the notch keeps both copies' values through a move."""
    c = load_case("crack_branching", REDUCED + ["coupling.x_interface_right=0.0"])
    fe, pd = build_solver("fe", c, "schwarz"), build_solver("pd", c, "schwarz")

    from pdfe.solvers.matching import lattice_occurrences

    def jump(s):
        """u_y = -1 um below the notch (and on a lower copy), +1 um above (and on an upper copy)."""
        occ = lattice_occurrences(s.x, 1e-9)
        twice = np.isin(
            occ[:, :2].view([("a", np.int64), ("b", np.int64)]).ravel(),
            occ[occ[:, 2] == 1, :2].copy().view([("a", np.int64), ("b", np.int64)]).ravel(),
        )
        up = np.where(twice, occ[:, 2] == 1, s.x[:, 1] > 0)
        u = np.zeros_like(s.x)
        u[:, 1] = np.where(up, 1e-6, -1e-6)
        return u, twice

    for s in (fe, pd):
        st = s.export_state()
        st["u"] = jump(s)[0].ravel()
        s.import_state(st)
    tr = rp.offer(fe, c, 0.006)
    fe2, _ = rp.commit(fe, c, tr)
    pd2, _ = rp.accept(pd, c, tr)
    for new in (fe2, pd2):
        want, twice = jump(new)
        left = new.x[:, 0] < 0.0  # where the field was set by hand (right of it, FE's interpolation)
        assert np.count_nonzero(twice) >= 2 and np.array_equal(new.u.reshape(-1, 2)[left], want[left])


def test_broken_bonds_and_counters_survive_a_move():
    """Bonds broken before the move stay broken after it (matched by their end points), the fracture counters
    carry over, and the zone's old bonds (no-fail while in the zone) become breakable inside the grown band."""
    c = wave()
    pd = build_solver("pd", c, "schwarz")
    fe = build_solver("fe", c, "schwarz")
    st = pd.export_state()
    j0 = build_fracture_junction(c)
    mid = 0.5 * (j0.pmb_x[j0.bonds.i] + j0.pmb_x[j0.bonds.j])
    brk = (np.abs(mid[:, 1]) < 0.4 * c.pd.dx) & (mid[:, 0] > -0.008) & (mid[:, 0] < -0.005)
    st["bonds"] = brk.astype(float)
    st["fracture"] = np.array([1.5e-6, float(brk.sum())])
    pd.import_state(st)
    tr = rp.offer(fe, c, 0.006)
    pd2, c2 = rp.accept(pd, c, tr)
    j1 = build_fracture_junction(c2)
    b1 = pd2.export_state()
    mid1 = 0.5 * (j1.pmb_x[j1.bonds.i] + j1.pmb_x[j1.bonds.j])
    want = (np.abs(mid1[:, 1]) < 0.4 * c.pd.dx) & (mid1[:, 0] > -0.008) & (mid1[:, 0] < -0.005)
    assert brk.sum() > 20 and np.array_equal(b1["bonds"] == 1.0, want)
    assert np.array_equal(b1["fracture"], st["fracture"])
    from pdfe.solvers.plate.pmb import NO_FAIL

    old_zone = (mid1[:, 0] > j0.x_Ib) & (mid1[:, 0] < j0.x_b) & (np.abs(mid1[:, 1]) < 0.004)
    assert old_zone.sum() > 0 and not np.any(j1.states[old_zone] & NO_FAIL)


def _state(s):
    return {k: v.copy() for k, v in s.export_state().items()}


def _same(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(
    "spoil, match",
    [
        (lambda t: setattr(t, "elements", np.concatenate([t.elements[:-1], t.elements[:1]])), "appears twice"),
        (lambda t: t.nodes.__setitem__((t.conn[1, 2], 0), t.nodes[t.conn[1, 2], 0] + 5e-4), "overlap|no area|not the"),
        (lambda t: t.nodes.__setitem__((0, 1), 0.5), "outside the plate"),
        (lambda t: setattr(t, "u", t.u[:-1]), "u has shape"),
        (lambda t: setattr(t, "a", t.a.ravel()), "a has shape"),
        (lambda t: t.v.__setitem__((3, 0), np.nan), "not finite"),
        (lambda t: setattr(t, "conn", t.conn[:, :3]), "conn has shape"),
        (lambda t: setattr(t, "elements", t.elements + 1), "are not the"),
        (lambda t: setattr(t, "step", t.step + 1), "step"),
        (lambda t: setattr(t, "x_right", -0.002), "only grows"),
    ],
)
def test_a_bad_transfer_is_refused_and_nothing_changes(spoil, match):
    c = wave()
    fe, pd = build_solver("fe", c, "schwarz"), build_solver("pd", c, "schwarz")
    fe0, pd0 = _state(fe), _state(pd)
    tr = rp.offer(fe, c, 0.006)
    assert _same(_state(fe), fe0)  # the offer is read-only
    spoil(tr)
    with pytest.raises(rp.RepartitionError, match=match):
        rp.accept(pd, c, tr)
    with pytest.raises(rp.RepartitionError, match=match):
        rp.commit(fe, c, tr)
    assert _same(_state(fe), fe0) and _same(_state(pd), pd0)
    assert c.coupling.x_interface_right == 0.0


@pytest.mark.parametrize(
    "x_right, match",
    [(0.0, "only grows"), (-0.004, "only grows"), (float("nan"), "only grows"), (0.0185, "less than 2 FE elements")],
)
def test_a_bad_move_is_refused_by_the_offer(x_right, match):
    c = wave()
    fe = build_solver("fe", c, "schwarz")
    with pytest.raises(rp.RepartitionError, match=match):
        rp.offer(fe, c, x_right)


def test_a_case_without_a_band_has_a_fixed_interface():
    c = load_case("crack_branching", REDUCED)
    fe = build_solver("fe", c, "schwarz")
    with pytest.raises(rp.RepartitionError, match="interface is fixed"):
        rp.offer(fe, c, 0.006)


def test_match_occurrences_pairs_each_occurrence_as_a_row_wise_unique_does():
    """solvers.matching.match_occurrences (what a move's state mapping and the recorder's snapshots of a moved band
    match by) against the same matching by np.unique(axis=0) (its former labelling), on random lattice sets with
    points listed twice and points the old set lacks."""
    from pdfe.solvers.matching import lattice_occurrences, match_occurrences

    def by_unique(old_x, new_x):
        a, b = lattice_occurrences(old_x, 1e-9), lattice_occurrences(new_x, 1e-9)
        _, ids = np.unique(np.vstack([a, b]), axis=0, return_inverse=True)
        ia, ib = ids.ravel()[: a.shape[0]], ids.ravel()[a.shape[0] :]
        order = np.argsort(ia)
        pos = np.clip(np.searchsorted(ia[order], ib), 0, max(ia.size - 1, 0))
        return np.where(ia[order][pos] == ib, order[pos], -1)

    rng = np.random.default_rng(7)
    for _ in range(30):
        old = rng.integers(0, 20, size=(int(rng.integers(1, 300)), 2)) * 1e-3
        new = np.vstack([old[rng.integers(0, len(old), 150)], rng.integers(0, 25, size=(40, 2)) * 1e-3])
        got = match_occurrences(new, old, 1e-9)
        assert np.array_equal(got, by_unique(old, new))
        hit = got >= 0
        assert np.array_equal(old[got[hit]], new[hit])
