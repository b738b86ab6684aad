"""The adaptive zone's indicator and rule (docs/adaptive.md): when to move the right interface of a PD band and
where to (pure: positions in m in, a decision out). Below :mod:`~pdfe.coupling_manager.layouts` (which checks a
case's rule) and :mod:`~pdfe.coupling_manager.adaptive` (which applies it)."""

from __future__ import annotations

import math
from dataclasses import dataclass

#: defaults (docs/adaptive.md): the check interval (s), the trigger distance and the margin (horizons)
ADAPT_EVERY, ADAPT_THRESHOLD_DELTA, ADAPT_MARGIN_DELTA = 2.5e-7, 6.0, 16.0


@dataclass(frozen=True)
class AdaptRule:
    """Move when the damage front comes within ``threshold`` (m) of the right interface; the new interface is the
    front + ``margin`` (m) rounded up to whole steps ``step`` (m, FE elements) from the starting interface ``base``
    (m), or the edge (inf) past ``x_max`` (m, the last interface that leaves 2 FE elements). Moving by whole FE
    elements makes every band's right end a translate of the first one (the same first FE element, the same
    zone weights on the PD grid): a move can take its critical step from the last one's
    (``solvers.plate.repartition.moved_critical_step`` checks it)."""

    every: int
    threshold: float
    margin: float
    x_max: float
    step: float = 0.0
    base: float = 0.0

    @classmethod
    def of(cls, case) -> AdaptRule:
        from pdfe.solvers.couplings.fracture_junction import fracture_layout

        s, d = case.schwarz, case.delta
        every = max(1, int(round((s.adapt_every or ADAPT_EVERY) / case.time.dt)))
        g = case.geometry
        lay = fracture_layout(case)
        x_max = g.x0 + g.Lx - 2 * case.fe.dx - (lay.x_b - lay.x_Ib) - case.pd.dx
        thr = s.adapt_threshold if s.adapt_threshold is not None else ADAPT_THRESHOLD_DELTA * d
        mar = s.adapt_margin if s.adapt_margin is not None else ADAPT_MARGIN_DELTA * d
        if mar <= thr:
            raise ValueError(
                f"schwarz.adapt_margin = {mar} m must exceed schwarz.adapt_threshold = {thr} m (a move would trigger "
                "the next at once)"
            )
        return cls(every, thr, mar, x_max, float(case.fe.dx), float(case.coupling.x_interface_right))

    def decide(self, front: float, x_right: float) -> float | None:
        """The new right interface (m; inf: to the edge) for a damage front at x = ``front`` (m; -inf: none) and the
        current interface ``x_right`` (m), or None (no move)."""
        if not math.isfinite(x_right) or front < x_right - self.threshold:
            return None
        new = front + self.margin
        if self.step > 0:
            new = self.base + math.ceil((new - self.base) / self.step - 1e-9) * self.step
        return new if new <= self.x_max else math.inf
