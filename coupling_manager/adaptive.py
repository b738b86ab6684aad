"""The adaptive PD zone: the band's right interface moves ahead of the crack at run time (docs/adaptive.md).

A fracture case with ``coupling.x_interface_right`` starts with PD on the band [x_a, x_b] (FE on both sides, the
graded fracture junction at each end). Every ``schwarz.adapt_every`` s the manager takes the PD side's damage and
finds the front of the new damage (the largest x of a node whose damage grew since the start); when it lies
within ``schwarz.adapt_threshold`` (default 6 delta) of the right interface x_Ib, the interface moves to the front
plus ``schwarz.adapt_margin`` (default 16 delta), rounded up to whole FE elements, or to the right edge when the
band would not leave 2 FE elements there (PD to the edge, the interface then fixed). The move is
``solvers.plate.repartition``'s (FE offers its elements, PD takes them with FE's field, FE lets them go, both
settle the new partition's acceleration).

:class:`AdaptRule` is the indicator and the rule (pure: positions in, a decision out); :func:`run_adaptive` the
in-process run (both solvers in this process, the direct data path's exchange each step), with the crack metrics
of :class:`~pdfe.coupling_manager.crack_metrics.CrackTracker`, each adaptation (time, size, energy change) and the
PD share over time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from pdfe.coupling_manager.adapt_rule import AdaptRule
from pdfe.coupling_manager.crack_metrics import CrackTracker, DamageAtInterface
from pdfe.coupling_manager.interface import CouplingError


def grown_damage(x: np.ndarray, phi: np.ndarray, x0: np.ndarray, phi0: np.ndarray, tol: float) -> np.ndarray:
    """Mask of the nodes ``x`` [n, 2] (m) whose damage ``phi`` exceeds their initial ``phi0`` (that of the node of
    ``x0`` at the same place, within ``tol`` m; 0 for a node that was not there)."""
    key = np.round(x / tol).astype(np.int64)
    key0 = np.round(x0 / tol).astype(np.int64)
    k = key[:, 0] * (1 << 31) + key[:, 1]
    k0 = key0[:, 0] * (1 << 31) + key0[:, 1]
    order = np.argsort(k0)
    pos = np.clip(np.searchsorted(k0[order], k), 0, k0.size - 1)
    hit = k0[order][pos] == k
    base = np.where(hit, phi0[order][pos], 0.0)
    return phi > base + 1e-9


def damage_front(x: np.ndarray, grown: np.ndarray) -> float:
    """The largest x (m) of the nodes where damage grew (``grown``); -inf when none did."""
    return float(x[grown, 0].max()) if np.any(grown) else -math.inf


def guarded_front(case, n: int, x, phi, x0, phi0, tol: float, margin: float) -> tuple[float, float]:
    """At committed step ``n``, the PD side's nodes ``x`` [n, 2] (m) with damage ``phi`` against their start
    (``x0``, ``phi0``; :func:`grown_damage`): the front of the new damage (m; -inf: none) and the band's right
    interface (m; inf: PD to the edge). DamageAtInterface when new damage lies within ``margin`` (m) of the left
    interface (which does not move) or the front reached the right one before a move."""
    grown = grown_damage(x, phi, x0, phi0, tol)
    front = damage_front(x, grown)
    x_left = case.coupling.x_interface
    if np.any(grown & (x[:, 0] <= x_left + margin)):
        raise DamageAtInterface(
            f"damage at t = {n * case.time.dt:.6g} s within schwarz.damage_margin = {margin:.3g} m of the "
            f"left interface x_I = {x_left} m (which does not move): move coupling.x_interface left",
            n,
        )
    x_right = case.coupling.x_interface_right
    x_right = math.inf if x_right is None else x_right
    if math.isfinite(x_right) and front > x_right - margin:
        raise DamageAtInterface(
            f"damage at t = {n * case.time.dt:.6g} s at x = {front:.6g} m reached the right interface "
            f"{x_right} m before a move (schwarz.adapt_every is too long or adapt_threshold too short)",
            n,
        )
    return front, x_right


@dataclass
class AdaptiveRun:
    """What :func:`run_adaptive` returns: the crack tracker, each adaptation, the PD share over time, the final
    solvers and case, the loop time (s)."""

    tracker: CrackTracker
    adaptations: list[dict] = field(default_factory=list)
    share_t: list[float] = field(default_factory=list)
    share: list[float] = field(default_factory=list)
    fe: object = None
    pd: object = None
    case: object = None
    loop_seconds: float = 0.0
    loop_cpu_seconds: float = 0.0
    status: str = "ok"
    error: str | None = None

    def metrics(self) -> dict:
        out = dict(self.tracker.metrics())
        out["pd_share_final"] = self.share[-1] if self.share else math.nan
        out["pd_share_mean"] = float(np.mean(self.share)) if self.share else math.nan
        out["adaptations"] = len(self.adaptations)
        out["loop_seconds"] = self.loop_seconds
        out["loop_cpu_seconds"] = self.loop_cpu_seconds
        out["status"] = self.status
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """crack_tip_t/x, x_pd and damage_pd (the last sample: one row), the PD share over time."""
        out = dict(self.tracker.arrays())
        f = self.pd.fields()
        out["x_pd"] = f["x"]
        out["damage_pd"] = f["damage"][None, :]
        out["pd_share_t"], out["pd_share"] = np.array(self.share_t), np.array(self.share)
        return out


def pd_share(fe, pd) -> float:
    """The share of the coupled model's nodes that are PD (the shared columns counted once, as FE's)."""
    n_pd = pd.x.shape[0] - pd.column.size
    return n_pd / (n_pd + fe.x.shape[0])


def _maps(fe, pd):
    from pdfe.coupling_manager.plate_coupling import coincident_pairs

    fi, pi = fe.describe(), pd.describe()
    return (
        coincident_pairs(pi.layer_x("zone_force"), fi.layer_x("zone_force_in"), 1e-9),
        coincident_pairs(fi.layer_x("zone_force"), pi.layer_x("zone_force_in"), 1e-9),
    )


def _energy(fe, pd) -> float:
    """K + U of the pair (J)."""
    return fe.energies()["total"] + pd.energies()["total"]


def run_adaptive(case, steps: int | None = None, log=None) -> AdaptiveRun:
    """The adaptive coupled run of a fracture case with a PD band, both solvers in this process (module
    docstring), to ``steps`` (default the case's). Damage that comes within ``schwarz.damage_margin`` of the left
    zone, or of a right interface that cannot move further, stops it (status ``damage_at_interface``)."""
    from pdfe.protocols.transport.peer import exchange_steps, run_pair
    from pdfe.solvers.plate import repartition as rp
    from pdfe.solvers.registry import build_solver

    if case.coupling.x_interface_right is None:
        raise ValueError("an adaptive run needs a PD band: set coupling.x_interface_right (m)")
    rule = AdaptRule.of(case)
    fe, pd = build_solver("fe", case, "schwarz"), build_solver("pd", case, "schwarz")
    tracker = CrackTracker(case, zone=None)
    res = AdaptiveRun(tracker)
    n_steps = case.n_steps if steps is None else steps
    f0 = pd.fields()
    x0, phi0 = f0["x"], f0["damage"]
    tol = 1e-3 * case.pd.dx
    tracker.sample(0, [f0])
    res.share_t.append(0.0)
    res.share.append(pd_share(fe, pd))
    w_fe, w_pd = _maps(fe, pd)
    margin = case.schwarz.damage_margin if case.schwarz.damage_margin is not None else 2.0 * case.delta
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    try:
        while n < n_steps:
            nxt = min(n_steps, (n // rule.every + 1) * rule.every, tracker.next_step(n) or n_steps)
            run_pair(
                exchange_steps(fe, "zone_force", "zone_force_in", w_fe, n + 1, nxt - n),
                exchange_steps(pd, "zone_force", "zone_force_in", w_pd, n + 1, nxt - n),
            )
            n = nxt
            if tracker.due(n):
                tracker.sample(n, [pd.fields()])
            if n % rule.every and n != n_steps:
                continue
            front, x_right = guarded_front(case, n, pd.x, pd.damage(), x0, phi0, tol, margin)
            target = rule.decide(front, x_right)
            if target is None:
                continue
            e0 = _energy(fe, pd)
            n_pd0 = pd.x.shape[0]
            tm = time.perf_counter()
            tr = rp.offer(fe, case, target)
            pd2, case2 = rp.accept(pd, case, tr)
            fe2, _ = rp.commit(fe, case, tr)
            w_fe, w_pd = _maps(fe2, pd2)
            rp.settle(fe2, pd2, w_fe, w_pd)
            fe, pd, case = fe2, pd2, case2
            e1 = _energy(fe, pd)
            move = {
                "t": n * case.time.dt,
                "step": n,
                "front": front,
                "x_right_from": x_right,
                "x_right_to": target,
                "elements": int(tr.elements.size),
                "pd_nodes_added": int(pd.x.shape[0] - n_pd0),
                "energy_before": e0,
                "energy_after": e1,
                "energy_change_rel": (e1 - e0) / e0 if e0 else 0.0,
                "seconds": time.perf_counter() - tm,
            }
            res.adaptations.append(move)
            res.share_t.append(n * case.time.dt)
            res.share.append(pd_share(fe, pd))
            if log is not None:
                log.info(
                    "adaptation at t = %.4g s: x_Ib %.6g -> %.6g m, %d elements to PD",
                    move["t"],
                    x_right,
                    target,
                    move["elements"],
                )
    except DamageAtInterface as err:
        res.status, res.error = "damage_at_interface", str(err)
    res.loop_seconds, res.loop_cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    res.share_t.append(n * case.time.dt)
    res.share.append(pd_share(fe, pd))
    res.fe, res.pd, res.case = fe, pd, case
    return res


#: the op's x_right for "PD to the right edge" (docs/protocol.md, "repartition")
EDGE = 1e300


def repartition_pair(sw, n: int, target: float):
    """Move the band's right interface of Schwarz run ``sw`` to ``target`` (m; inf: the right edge) at committed
    step ``n`` by the protocol op ``repartition`` on both endpoints (FE offers, PD accepts, FE commits, both settle
    on each other's partial force at the shared columns; docs/protocol.md), and rebuild the manager's maps from the
    replies' new descriptions (the handshake's checks). Sets ``sw.case`` (the moved band), ``sw.fe_info``,
    ``sw.pd_info``, ``sw.ifc``; returns the transfer FE offered and the moved case. A run's move and a resume's
    replay of the recorded moves (``adaptive_restart.replay``, at step 0) are this one sequence."""
    from pdfe.coupling_manager.layouts import layout_of
    from pdfe.protocols.wire import map_interface
    from pdfe.solvers.plate.repartition import band_case

    fe, pd = sw.fe, sw.pd
    x_w = EDGE if math.isinf(target) else float(target)
    _, tr = fe.repartition("offer", n, x_w)
    _, out_pd = pd.repartition("accept", n, x_w, tr)
    _, out_fe = fe.repartition("commit", n, x_w, tr)
    case = band_case(sw.case, target)
    at0 = [i.model_copy(update={"step_index": 0}) for i in (fe.info, pd.info)]  # the handshake's checks
    ifc = layout_of(case).couple(case, *at0)
    fe.repartition("settle", n, x_w, {"force": map_interface(ifc.w_fe, out_pd["force"])})
    pd.repartition("settle", n, x_w, {"force": map_interface(ifc.w_pd, out_fe["force"])})
    sw.case, sw.fe_info, sw.pd_info, sw.ifc = case, fe.info, pd.info, ifc
    return tr, case


def match_rows(x_new: np.ndarray, x_old: np.ndarray, tol: float) -> np.ndarray:
    """For each node of ``x_new`` [n, dim] (m) the index of the node of ``x_old`` at the same place and occurrence,
    -1 where there is none: :func:`pdfe.solvers.matching.match_occurrences`, the matching a move's state mapping
    uses, for the recorder's snapshots of a moved band (the run loops import no solver module)."""
    from pdfe.solvers.matching import match_occurrences

    return match_occurrences(x_new, x_old, tol)


class Adapter:
    """The adaptive band inside a Schwarz run in peer mode (docs/adaptive.md): the rule of :func:`run_adaptive`
    checked every ``adapt_every`` on the PD endpoint's damage, the move by the protocol op ``repartition`` on the
    two endpoints (in process or solver processes alike), the manager's maps rebuilt from the replies' new
    descriptions; :meth:`check` says whether the direct data path must be set up again."""

    def __init__(self, sw, rec):
        case = sw.case
        if case.coupling.x_interface_right is None:
            raise CouplingError("schwarz.adaptive = true needs a PD band: set coupling.x_interface_right (m)")
        self.sw, self.rec = sw, rec
        self.rule = AdaptRule.of(case)
        f0 = sw.pd.fields()
        self.x0, self.phi0 = f0["x"], f0["damage"]
        self.tol = 1e-3 * case.pd.dx
        self.margin = case.schwarz.damage_margin if case.schwarz.damage_margin is not None else 2.0 * case.delta
        self.adaptations: list[dict] = []
        self.share_t, self.share = [sw.committed * case.time.dt], [self.pd_share()]

    def pd_share(self) -> float:
        """The share of the coupled model's nodes that are PD (the shared columns counted once, as FE's)."""
        fi, pi = self.sw.fe_info, self.sw.pd_info
        n_pd = pi.n_nodes - len(pi.layers[self.sw.ifc.pd_in].nodes)
        return n_pd / (n_pd + fi.n_nodes)

    def limit(self, first: int, m: int) -> int:
        """How many steps from ``first`` on (at most ``m``) before the next check."""
        every = self.rule.every
        return max(1, min(m, ((first - 1) // every + 1) * every - first + 1))

    def check(self, n: int) -> bool:
        """At committed step ``n``: the rule; a move when due (True: the layers changed). DamageAtInterface when
        new damage is within the margin of the left interface, or reached the right one before a move."""
        sw, case = self.sw, self.sw.case
        if n % self.rule.every and n != case.n_steps:
            return False
        f = sw.pd.fields()
        front, x_right = guarded_front(case, n, f["x"], f["damage"], self.x0, self.phi0, self.tol, self.margin)
        target = self.rule.decide(front, x_right)
        if target is None:
            return False
        self.move(n, front, x_right, target)
        return True

    def move(self, n: int, front: float, x_right: float, target: float) -> None:
        """offer, accept, commit, settle at committed step ``n`` (docs/protocol.md), the maps rebuilt."""
        sw = self.sw
        sw.fetch_history()  # the rows so far (a moved solver in process keeps its history from the move on)
        fe, pd = sw.fe, sw.pd
        e0 = fe.energies()["total"] + pd.energies()["total"]
        n_pd0 = sw.pd_info.n_nodes
        tm = time.perf_counter()
        tr, case = repartition_pair(sw, n, target)
        self.rec.infos = [fe.info, pd.info]
        e1 = fe.energies()["total"] + pd.energies()["total"]
        mv = {
            "t": n * case.time.dt,
            "step": n,
            "front": front,
            "x_right_from": x_right,
            "x_right_to": None if math.isinf(target) else target,  # None: PD to the right edge
            "elements": int(tr["elements"].size),
            "pd_nodes_added": int(pd.info.n_nodes - n_pd0),
            "energy_before": e0,
            "energy_after": e1,
            "energy_change_rel": (e1 - e0) / e0 if e0 else 0.0,
            "seconds": time.perf_counter() - tm,
        }
        self.adaptations.append(mv)
        self.share_t.append(n * case.time.dt)
        self.share.append(self.pd_share())
        sw.log.info(
            "adaptation at t = %.6g s (step %d): damage front x = %.6g m, x_Ib %.6g -> %s m, %d elements and %d "
            "nodes to PD, K + U %.6g -> %.6g J (%.3g relative), PD share %.4f, %.3f s",
            mv["t"],
            n,
            front,
            x_right,
            "the right edge" if math.isinf(target) else f"{target:.6g}",
            mv["elements"],
            mv["pd_nodes_added"],
            e0,
            e1,
            mv["energy_change_rel"],
            self.share[-1],
            mv["seconds"],
        )

    def finish(self, n: int) -> tuple[dict, dict[str, np.ndarray]]:
        """(metrics, result arrays) of the adaptation at the end (committed step ``n``)."""
        self.share_t.append(n * self.sw.case.time.dt)
        self.share.append(self.pd_share())
        share_t, share = np.array(self.share_t), np.array(self.share)
        xr = self.sw.case.coupling.x_interface_right
        metrics = {
            "adaptive": True,
            "adaptations": self.adaptations,
            "n_adaptations": len(self.adaptations),
            "pd_share_initial": float(share[0]),
            "pd_share_final": float(share[-1]),
            "pd_share_mean": float(np.mean(share)),
            "x_interface_right_final": xr,  # None: PD to the right edge
        }
        return metrics, {"pd_share_t": share_t, "pd_share": share}
