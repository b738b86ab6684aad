"""Restart files of an adaptive run (docs/adaptive.md section 4, docs/protocol.md section 9): a run whose PD band
moved continues from its ``checkpoint.npz`` bit for bit.

A moved partition is not something a solver can be told to build from scratch: the band after a move is the
product of the moves before it (each move's critical step is the smaller of the last one and its strip's, and
what a move builds may depend on the band it grows). So the restart file records the **moves** and the resumed
run **replays** them: both solvers, launched fresh from the case (step 0), are sent the recorded ``repartition``
sequence (offer, accept, commit, settle at each recorded x_Ib, at step 0, as :meth:`Adapter.move
<pdfe.coupling_manager.adaptive.Adapter.move>` sends it), which rebuilds the partition the checkpoint's states
belong to; then ``state_set`` brings back both states (their arrays of the moved shapes). A move's structure
depends on the sequence of x_Ib values only, never on the state it carries over (which ``state_set`` replaces).

What the file adds (``meta``: ``adaptive`` true, ``x_interface_right`` the band's x_Ib at the step (null: PD to
the right edge), ``adaptations`` their count; arrays under ``manager/adapt/``):

* ``moves`` [k, 11] float64: per adaptation the fields of :data:`MOVE_FIELDS` (``x_right_to`` inf: to the edge);
* ``share_t``, ``share`` [k + 1]: the PD share at the start and after each move (s, -).

Nothing is trusted: :func:`moves_of` checks the moves against the case before anything is launched (shape,
whole steps at the rule's checks before the checkpoint's step, one per check, t = step dt, each move from the
last one's x_Ib to a larger one starting at the case's ``coupling.x_interface_right``, x_Ib the rule's decision
for the recorded damage front, the energy change that of the energies, x_Ib of the meta that of the last move,
the share history's length and range); the replay is checked by the solvers as any move is, its element and node
counts against the recorded ones, and :func:`check_states` compares each state array with the replayed solver's
(``state_get``) before ``state_set``. A refusal is a ValueError naming the field, the value and what would be
valid (exit 2), before any state is set.
"""

from __future__ import annotations

import math

import numpy as np

from pdfe.coupling_manager.checkpoint import FILE
from pdfe.coupling_manager.interface import CouplingError

#: the columns of ``manager/adapt/moves`` (an adaptation's entry of metrics.json, in this order)
MOVE_FIELDS = (
    "t",
    "step",
    "front",
    "x_right_from",
    "x_right_to",
    "elements",
    "pd_nodes_added",
    "energy_before",
    "energy_after",
    "energy_change_rel",
    "seconds",
)
_WHOLE = ("step", "elements", "pd_nodes_added")


def restart_state(adapter) -> tuple[dict, dict[str, np.ndarray]]:
    """(the meta entries, the ``manager/`` arrays) of an :class:`~pdfe.coupling_manager.adaptive.Adapter` at a
    checkpoint (module docstring)."""
    rows = [[math.inf if m[k] is None else float(m[k]) for k in MOVE_FIELDS] for m in adapter.adaptations]
    moves = np.array(rows, dtype=np.float64).reshape(-1, len(MOVE_FIELDS))
    meta = {
        "adaptive": True,
        "x_interface_right": adapter.sw.case.coupling.x_interface_right,
        "adaptations": len(rows),
    }
    arrays = {
        "adapt/moves": moves,
        "adapt/share_t": np.array(adapter.share_t, dtype=np.float64),
        "adapt/share": np.array(adapter.share, dtype=np.float64),
    }
    return meta, arrays


def _refuse(what: str) -> ValueError:
    return ValueError(f"{FILE} {what}")


def moves_of(cp, case) -> list[dict]:
    """The adaptations recorded in the restart file ``cp`` of an adaptive ``case`` (the dicts of metrics.json's
    ``adaptations``), checked against the case (module docstring); ValueError naming what does not fit."""
    from pdfe.coupling_manager.adapt_rule import AdaptRule

    meta, man = cp.meta, cp.manager
    if meta.get("adaptive") is not True:
        raise _refuse(
            f"says adaptive = {str(meta.get('adaptive'))[:40]}: it was written by a run without schwarz.adaptive, "
            "the case has schwarz.adaptive = true"
        )
    moves = man.get("adapt/moves")
    if moves is None or moves.dtype.kind != "f" or moves.ndim != 2 or moves.shape[1] != len(MOVE_FIELDS):
        got = "none" if moves is None else f"{moves.dtype} {list(moves.shape)}"
        raise _refuse(f"has manager/adapt/moves of {got}, expected float64 [k, {len(MOVE_FIELDS)}]")
    k = moves.shape[0]
    rule = AdaptRule.of(case)
    checks = (cp.step - 1) // rule.every if cp.step > 0 else 0  # the rule's checks before the checkpoint's step
    if k > checks:
        raise _refuse(
            f"has {k} adaptations, but the rule checks {checks} times before step {cp.step} (one move per check, "
            f"every {rule.every} steps)"
        )
    if meta.get("adaptations") != k:
        raise _refuse(f"says adaptations = {str(meta.get('adaptations'))[:40]}, but manager/adapt/moves holds {k}")
    col = {name: moves[:, i] for i, name in enumerate(MOVE_FIELDS)}
    finite = np.isfinite(moves)
    finite[:, MOVE_FIELDS.index("x_right_to")] |= np.isposinf(col["x_right_to"])
    edge = np.isposinf(col["x_right_to"])
    if not finite.all() or (k and edge[:-1].any()):
        raise _refuse("has adaptations with values that are not finite (x_right_to inf, PD to the edge, last only)")
    for name in _WHOLE:
        v = col[name]
        if np.any(v != np.round(v)) or np.any(v < (0 if name == "step" else 1)) or np.any(v > 2**53):
            raise _refuse(f"has adaptation {name} values {v[:6].tolist()}: whole numbers >= 1 expected")
    steps = col["step"].astype(np.int64)
    bad = (steps % rule.every != 0) | (steps <= 0) | (steps >= cp.step)
    if np.any(bad) or np.any(np.diff(steps) <= 0):
        i = int(np.flatnonzero(bad)[0]) if np.any(bad) else int(np.flatnonzero(np.diff(steps) <= 0)[0]) + 1
        raise _refuse(
            f"has adaptation {i} at step {int(steps[i])}: valid are increasing multiples of {rule.every} (the rule's "
            f"checks, schwarz.adapt_every) in 1..{cp.step - 1}, one per check"
        )
    if np.any(col["t"] != steps * case.time.dt):
        i = int(np.flatnonzero(col["t"] != steps * case.time.dt)[0])
        raise _refuse(
            f"has adaptation {i} at t = {float(col['t'][i])!r} s, but its step {int(steps[i])} is at t = "
            f"{float(steps[i] * case.time.dt)!r} s"
        )
    x0 = case.coupling.x_interface_right
    expect_from = np.r_[x0, col["x_right_to"][:-1]] if k else np.zeros(0)
    for i in range(k):
        a, b, want = (float(v) for v in (col["x_right_from"][i], col["x_right_to"][i], expect_from[i]))
        if a != want or not b > a:
            raise _refuse(
                f"has adaptation {i} moving x_Ib from {a!r} to {b!r} m: valid is a move from {want!r} m "
                "(coupling.x_interface_right, then each move's x_Ib) to a larger x"
            )
    for i in range(k):  # the rule's decision (AdaptRule.decide) and the energies as the run computed them
        front, to, fr = col["front"][i], col["x_right_to"][i], col["x_right_from"][i]
        e0, e1, rel = col["energy_before"][i], col["energy_after"][i], col["energy_change_rel"][i]
        decided = rule.decide(float(front), float(fr))
        if decided is None or decided != to:
            raise _refuse(
                f"has adaptation {i} with the damage front at x = {float(front)!r} m and x_Ib {float(fr)!r} -> "
                f"{float(to)!r} m: valid is a front within schwarz.adapt_threshold = {rule.threshold} m of x_Ib and "
                f"x_Ib then the front + schwarz.adapt_margin = {rule.margin} m rounded up to whole FE elements "
                f"({rule.step} m) from {rule.base} m (inf past {rule.x_max} m): here {decided} m"
            )
        if e0 < 0 or e1 < 0 or col["seconds"][i] < 0 or rel != ((e1 - e0) / e0 if e0 else 0.0):
            raise _refuse(
                f"has adaptation {i} with energy_before {float(e0)!r}, energy_after {float(e1)!r}, "
                f"energy_change_rel {float(rel)!r}, seconds {float(col['seconds'][i])!r}: valid are energies >= 0 J, "
                "energy_change_rel = (after - before) / before, seconds >= 0"
            )
    last = (None if math.isinf(col["x_right_to"][-1]) else float(col["x_right_to"][-1])) if k else x0
    if meta.get("x_interface_right", "missing") != last:
        raise _refuse(
            f"says x_interface_right = {str(meta.get('x_interface_right', 'missing'))[:40]} m, but its {k} "
            f"adaptations (from coupling.x_interface_right = {x0} m) end at x_Ib = {last} m (null: the right edge)"
        )
    share_t, share = man.get("adapt/share_t"), man.get("adapt/share")
    ok = all(a is not None and a.dtype.kind == "f" and a.shape == (k + 1,) for a in (share_t, share))
    if not ok or not (np.all(np.isfinite(share_t)) and np.all((share > 0) & (share <= 1))):
        shapes = [None if a is None else list(a.shape) for a in (share_t, share)]
        raise _refuse(
            f"has manager/adapt/share_t, share of shapes {shapes}: expected [{k + 1}] each (the start and one per "
            "adaptation), shares in (0, 1]"
        )
    if share_t[0] != 0.0 or np.any(share_t[1:] != col["t"]):
        raise _refuse(
            f"has manager/adapt/share_t {share_t[:6].tolist()}: expected 0 then the adaptations' times "
            f"{col['t'][:5].tolist()}"
        )
    out = []
    for i in range(k):
        m = {name: float(col[name][i]) for name in MOVE_FIELDS}
        for name in _WHOLE:
            m[name] = int(col[name][i])
        m["x_right_to"] = None if math.isinf(m["x_right_to"]) else m["x_right_to"]
        out.append(m)
    return out


def replay(sw, moves: list[dict]) -> list[tuple[int, list]]:
    """Rebuild the partition of the restart file on the fresh solvers of Schwarz run ``sw`` (both at step 0): each
    recorded move by the protocol op ``repartition`` (offer, accept, commit, settle, as a run sends it), the
    manager's maps rebuilt. Returns the partitions' descriptions ([(the step of the move that made it, -1 for
    the start), [FE info, PD info]]); CouplingError when a solver refuses a move."""
    import time

    from pdfe.coupling_manager.adaptive import repartition_pair
    from pdfe.protocols.transport.failure import SolverFailure

    pd = sw.pd
    parts = [(-1, [sw.fe_info, sw.pd_info])]
    t0 = time.perf_counter()
    for i, mv in enumerate(moves):
        target = math.inf if mv["x_right_to"] is None else mv["x_right_to"]
        n_pd0 = sw.pd_info.n_nodes
        try:
            tr, _ = repartition_pair(sw, 0, target)
        except (SolverFailure, ValueError) as err:
            raise CouplingError(
                f"--resume: {FILE}'s adaptation {i} (step {mv['step']}, x_Ib {mv['x_right_from']} -> "
                f"{mv['x_right_to']} m) cannot be made again on the case's solvers: {err}"
            ) from None
        n_el, n_pd = int(np.asarray(tr["elements"]).size), pd.info.n_nodes - n_pd0
        if (n_el, n_pd) != (mv["elements"], mv["pd_nodes_added"]):
            raise CouplingError(
                f"--resume: {FILE}'s adaptation {i} (x_Ib {mv['x_right_from']} -> {mv['x_right_to']} m) says "
                f"elements = {mv['elements']}, pd_nodes_added = {mv['pd_nodes_added']}; made again on the case's "
                f"solvers it hands {n_el} elements and adds {n_pd} PD nodes"
            )
        parts.append((mv["step"], [sw.fe.info, pd.info]))
    if moves:
        x = sw.case.coupling.x_interface_right
        sw.log.info(
            "resuming an adaptive run: its %d moves made again (x_Ib now %s), %.3f s",
            len(moves),
            "the right edge" if x is None else f"{x:.6g} m",
            time.perf_counter() - t0,
        )
    return parts


def check_states(sw, cp) -> None:
    """Refuse (CouplingError) a state of the restart file whose arrays are not those of the replayed solvers
    (names and shapes of their ``state_get`` at step 0), naming the array, its shape and the valid one."""
    x = sw.case.coupling.x_interface_right
    where = "the right edge" if x is None else f"x_Ib = {x} m"
    for k, ep in enumerate(sw.endpoints):
        want = {n: np.shape(v) for n, v in ep.state_get(0).items()}
        got = {n: np.shape(v) for n, v in cp.states[k].items()}
        for name in sorted(set(want) | set(got)):
            if want.get(name) != got.get(name):
                have = "none" if name not in got else list(got[name])
                valid = "none (no such array)" if name not in want else list(want[name])
                raise CouplingError(
                    f"--resume: {FILE} has s{k}/state/{name} of shape {have}, the {ep.name} solver of the band with "
                    f"{where} (after the file's {cp.meta.get('adaptations')} adaptations) takes {valid}"
                )


def infos_at(parts: list[tuple[int, list]]):
    """The solvers' descriptions in force at a snapshot of step ``s`` (taken before that step's move)."""

    def at(s: int) -> list:
        return [infos for step, infos in parts if step < s][-1]

    return at


def restore(adapter, cp, moves: list[dict]) -> None:
    """The adapter's record (adaptations, PD share over time) as the restart file has it."""
    adapter.adaptations = [dict(m) for m in moves]
    adapter.share_t = [float(v) for v in cp.manager["adapt/share_t"]]
    adapter.share = [float(v) for v in cp.manager["adapt/share"]]
