"""The PD side of the graded fracture junction (solvers/plate/zone_fracture.py): the split step is the whole step,
bitwise, breaking included; its early output is the next step's; a resumed solver continues bitwise."""

import numpy as np
from crack_plates import REDUCED_CRACK

from pdfe.cases import load_case
from pdfe.protocols.lifecycle import capabilities
from pdfe.solvers.plate.factory import ZONE_IN, ZONE_OUT
from pdfe.solvers.registry import build_solver

REDUCED = REDUCED_CRACK


def pd_side():
    return build_solver("pd", load_case("crack_branching", REDUCED), "schwarz")


def column_forces(n_steps: int, n_nodes: int) -> list[np.ndarray]:
    """Forces (N) standing in for the FE side's on the column: smooth in time, random in space."""
    rng = np.random.default_rng(7)
    shape = rng.normal(size=(n_nodes, 2))
    return [1e-3 * np.sin(0.05 * k) * shape for k in range(n_steps)]


def test_describe_layers_and_capabilities():
    s = pd_side()
    info = s.describe()
    assert info.explicit_interface and "split-step" in capabilities(s)
    assert {n: (li.role, li.quantity) for n, li in info.layers.items()} == {
        ZONE_IN: ("input", "force"),
        ZONE_OUT: ("output", "force"),
    }
    assert info.coupling_zone is not None and info.coupling_zone[0] < info.coupling_zone[1]
    assert s.fields()["damage"].shape == (info.x.shape[0],)


def test_split_step_is_the_whole_step_and_early_output_the_next():
    """60 steps with the load breaking bonds from step 35 on: the phases give bitwise the whole step, and
    early_output (after the input of step n+1) is bitwise the trial_values of step n+2."""
    a, b = pd_side(), pd_side()
    n_col = len(a.describe().layers[ZONE_IN].nodes)
    forces = column_forces(61, n_col)
    b.predict()
    nxt = b.trial_values(ZONE_OUT)
    for k in range(60):
        a.set_interface(ZONE_IN, forces[k])
        a.step()
        out_a = a.get_interface(ZONE_OUT)
        a.commit()
        assert np.array_equal(nxt, out_a)
        b.interior()
        b.set_interface(ZONE_IN, forces[k])
        early = b.early_output(ZONE_OUT)
        b.correct()
        b.commit()
        b.predict()
        nxt = b.trial_values(ZONE_OUT)
        assert np.array_equal(early, nxt)
        for key in ("u", "v", "a"):
            assert np.array_equal(a.fields()[key], b.fields()[key])
    assert a.fracture_energies()["broken_bonds"] > 0
    assert np.array_equal(a.broken(), b.broken()) and np.array_equal(a.damage(), b.damage())


def test_export_import_resumes_bitwise():
    a, c = pd_side(), pd_side()
    n_col = len(a.describe().layers[ZONE_IN].nodes)
    forces = column_forces(70, n_col)
    for k in range(70):
        if k == 40:
            c.import_state(a.export_state())
        for s in (a, c) if k >= 40 else (a,):
            s.set_interface(ZONE_IN, forces[k])
            s.step()
            s.commit()
    assert a.fracture_energies()["broken_bonds"] > 0
    for key in ("u", "v", "a", "damage"):
        assert np.array_equal(a.fields()[key], c.fields()[key])
    assert a.energies() == c.energies()
