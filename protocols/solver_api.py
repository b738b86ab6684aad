"""The solver lifecycle every solver implements, in process or behind a socket.

Call order for one time step n -> n+1 (checked at run time by the solvers):

    describe()                       once, before anything else
    set_interface(layer, u)          0..k times: Dirichlet data (m) at t_{n+1} on an input layer
    step()                           trial step from the last *committed* state (t_n)
    get_interface(layer)             0..k times: trial displacements (m) at t_{n+1}
    ... repeat set_interface/step/get_interface as often as the iteration needs ...
    commit()  or  rollback()         accept the trial state as t_{n+1}, or discard it

`step()` is a pure function of the committed state and the interface data set for the
trial, so a step redone after `rollback()` (or simply stepped again) is bitwise identical.
The same lifecycle goes onto the wire unchanged (see ``docs/protocol.md``).
"""

from __future__ import annotations

import abc
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

PROTOCOL_VERSION = 1

LayerRole = Literal["input", "output"]


class LayerInfo(BaseModel):
    """A named set of nodes through which a solver exchanges interface values.

    An *input* layer receives Dirichlet displacements; an *output* layer is read.
    ``nodes`` are indices into the solver's node array, ``x`` their coordinates (m).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    role: LayerRole
    nodes: list[int]
    x: list[float]


class SubdomainInfo(BaseModel):
    """A part of a solver's nodes that belongs to one model (``fe`` or ``pd``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: Literal["fe", "pd"]
    nodes: list[int]
    """Indices of the nodes whose fields belong to this model (free and prescribed)."""


class SolverInfo(BaseModel):
    """What a solver says about itself at the handshake."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    protocol_version: int = PROTOCOL_VERSION
    kind: str = Field(description="solver kind, e.g. 'fe', 'pd', 'arlequin', 'splice'")
    name: str = Field(description="human-readable name of this instance")
    x: list[float] = Field(description="node coordinates (m), one per degree of freedom")
    layers: dict[str, LayerInfo] = Field(default_factory=dict)
    subdomains: dict[str, SubdomainInfo] = Field(default_factory=dict)
    dt: float = Field(gt=0, description="time step (s) the solver was configured with")
    dt_critical: float = Field(gt=0, description="largest stable explicit time step (s); inf if unconditionally stable")
    step_index: int = Field(ge=0, description="index n of the last committed step")
    t: float = Field(description="time (s) of the last committed step")
    explicit_interface: bool = Field(
        description=(
            "True when the output-layer values of a trial step do not depend on the input-layer "
            "values of that step (explicit central differences): one exchange per step reaches "
            "the Schwarz fixed point"
        )
    )


class CallOrderError(RuntimeError):
    """A lifecycle method was called out of order; the message says what to call first."""


class Solver(abc.ABC):
    """Abstract solver lifecycle (see the module docstring for the call order)."""

    @abc.abstractmethod
    def describe(self) -> SolverInfo:
        """Return the solver's self-description (nodes, layers, dt, critical dt)."""

    @abc.abstractmethod
    def set_interface(self, layer: str, values: np.ndarray) -> None:
        """Prescribe displacements (m) at t_{n+1} on input layer ``layer`` for the next trial step."""

    @abc.abstractmethod
    def step(self) -> None:
        """Compute the trial state at t_{n+1} from the last committed state at t_n."""

    @abc.abstractmethod
    def get_interface(self, layer: str) -> np.ndarray:
        """Return trial displacements (m) at t_{n+1} on ``layer`` (call after ``step``)."""

    @abc.abstractmethod
    def commit(self) -> None:
        """Accept the trial state as the new committed state (n -> n+1)."""

    @abc.abstractmethod
    def rollback(self) -> None:
        """Discard the trial state; the committed state is unchanged."""

    @abc.abstractmethod
    def fields(self) -> dict[str, np.ndarray]:
        """Committed fields: ``x`` (m), ``u`` (m), ``v`` (m/s), ``a`` (m/s^2), all nodes."""

    @abc.abstractmethod
    def energies(self) -> dict[str, float]:
        """Committed energies (J): ``kinetic``, ``strain``, ``total``."""

    @abc.abstractmethod
    def probe_history(self, first_row: int = 0) -> dict[str, np.ndarray]:
        """Rows recorded at each commit from ``first_row`` on (row 0 is the initial state):
        ``step`` (index), ``t`` (s), ``probes`` (m; one column per probe node, the bar end
        x = L when the solver holds it), ``kinetic`` and ``strain`` energies (J)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources (sockets, processes). Default: nothing to release."""
