"""Under-relaxation of the Schwarz interface iteration: constant and Aitken (dynamic) factors.

The iterate g (interface displacements, m) is updated as g <- g + omega_k r_k with the residual
r_k = H(g_k) - g_k. Aitken's factor (Irons & Tuck; as preCICE's "aitken" acceleration):
omega_k = -omega_{k-1} r_{k-1}.(r_k - r_{k-1}) / |r_k - r_{k-1}|^2, restarted every time step.
"""

from __future__ import annotations

import numpy as np


class ConstantRelaxation:
    """g <- g + omega r with a fixed omega in (0, 1]."""

    def __init__(self, omega: float):
        self.omega0 = self.omega = float(omega)

    def reset(self) -> None:
        """Start a new time step."""
        self.omega = self.omega0

    def update(self, g: np.ndarray, r: np.ndarray) -> np.ndarray:
        return g + self.omega * r


class AitkenRelaxation(ConstantRelaxation):
    """Dynamic omega from the last two residuals; the first iteration of a step uses omega0."""

    def __init__(self, omega: float, omega_max: float = 5.0):
        super().__init__(omega)
        self.omega_max = omega_max
        self._r_prev: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self._r_prev = None

    def update(self, g: np.ndarray, r: np.ndarray) -> np.ndarray:
        if self._r_prev is not None:
            dr = r - self._r_prev
            denom = float(dr @ dr)
            if denom > 0:
                w = -self.omega * float(self._r_prev @ dr) / denom
                self.omega = float(np.clip(w, -self.omega_max, self.omega_max)) or self.omega0
        self._r_prev = r.copy()
        return g + self.omega * r


def make_relaxation(kind: str, omega: float) -> ConstantRelaxation:
    """'constant' or 'aitken' with (initial) factor omega."""
    if kind == "constant":
        return ConstantRelaxation(omega)
    if kind == "aitken":
        return AitkenRelaxation(omega)
    raise ValueError(f"schwarz.relaxation = {kind!r}; valid: 'constant', 'aitken'")
