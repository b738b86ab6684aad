"""Schemas of every request and reply of the solver protocol (see ``docs/protocol.md``).

A message is a ZeroMQ multipart message: frame 0 is a msgpack map validated by one of the
models below; the remaining frames are the raw little-endian float64 bytes of the arrays the
map's ``arrays`` field lists, in that order, each with its shape. Nothing is pickled.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from protocols.solver_api import PROTOCOL_VERSION, SolverInfo

ArrayShapes = dict[str, list[int]]


class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- requests ---------------------------------------------------------------------------------
class Request(_Msg):
    """Common fields: operation, request id, and the time-step / iteration the request is for.

    ``step`` is the index of the step the request concerns (the trial step n+1 for ``advance``
    and ``commit``); ``iter`` the coupling iteration (1, 2, ...). A request repeated with the
    same (op, step, iter) is answered from the reply cache and never executed twice.
    """

    op: str
    id: int = Field(ge=0)
    step: int = Field(0, ge=0)
    iter: int = Field(0, ge=0)
    arrays: ArrayShapes = Field(default_factory=dict)


class HelloRequest(Request):
    """Handshake: the client's protocol version and name. Must be the first request."""

    op: Literal["hello"] = "hello"
    protocol_version: int = PROTOCOL_VERSION
    client: str = "pdfe-manager"


class AdvanceRequest(Request):
    """set_interface for every array in ``arrays`` (input layers), step, get_interface for ``outputs``."""

    op: Literal["advance"] = "advance"
    outputs: list[str] = Field(default_factory=list)
    commit_step: int | None = Field(
        None, ge=1, description="first commit the pending trial as this step (= step - 1): saves a round trip per step"
    )


class CommitRequest(Request):
    op: Literal["commit"] = "commit"


class RollbackRequest(Request):
    op: Literal["rollback"] = "rollback"


class CheckpointRequest(Request):
    """Optional capability ``checkpoint``: remember the committed state (no trial pending)."""

    op: Literal["checkpoint"] = "checkpoint"


class RestoreRequest(Request):
    """Return to the checkpointed state; the steps committed since are forgotten."""

    op: Literal["restore"] = "restore"


class FieldsRequest(Request):
    """Committed fields x, u, v, a (all nodes)."""

    op: Literal["fields"] = "fields"


class EnergiesRequest(Request):
    op: Literal["energies"] = "energies"


class HistoryRequest(Request):
    """Rows of the per-commit probe/energy record from ``first_row`` on."""

    op: Literal["history"] = "history"
    first_row: int = Field(0, ge=0)


class ShutdownRequest(Request):
    op: Literal["shutdown"] = "shutdown"


class PeerBindRequest(Request):
    """Optional capability ``peer-explicit``: bind a PAIR socket for direct interface exchange."""

    op: Literal["peer_bind"] = "peer_bind"
    endpoint: str = "tcp://127.0.0.1:*"


class PeerConnectRequest(Request):
    """Connect the PAIR socket to the peer's bound endpoint."""

    op: Literal["peer_connect"] = "peer_connect"
    endpoint: str


class PeerSetupRequest(Request):
    """What to send and how to map what is received: arrays = {"weights": [n_in, n_peer_out]}.

    Each step the solver sends its ``send_layer`` trial values and sets its ``recv_layer``
    input to ``weights @ received``.
    """

    op: Literal["peer_setup"] = "peer_setup"
    send_layer: str
    recv_layer: str
    peer_timeout_s: float = Field(5.0, gt=0)


class RunRequest(Request):
    """Advance and commit ``n_steps`` steps, exchanging interface data with the peer each step.

    ``step`` is the first step to compute (last committed + 1).
    """

    op: Literal["run"] = "run"
    n_steps: int = Field(ge=1)


REQUESTS: dict[str, type[Request]] = {
    m.model_fields["op"].default: m
    for m in (
        HelloRequest, AdvanceRequest, CommitRequest, RollbackRequest, CheckpointRequest, RestoreRequest,
        FieldsRequest, EnergiesRequest,
        HistoryRequest, ShutdownRequest, PeerBindRequest, PeerConnectRequest, PeerSetupRequest, RunRequest,
    )
}


# -- replies ----------------------------------------------------------------------------------
class Reply(_Msg):
    ok: bool = True
    id: int = Field(ge=0)
    arrays: ArrayShapes = Field(default_factory=dict)


class HelloReply(Reply):
    protocol_version: int
    info: SolverInfo
    capabilities: list[str] = Field(default_factory=list)


class AdvanceReply(Reply):
    """Output layer values travel as arrays named after their layers."""


class CommitReply(Reply):
    step: int = Field(ge=0, description="index of the last committed step")
    t: float


class EnergiesReply(Reply):
    energies: dict[str, float]


class PeerBindReply(Reply):
    endpoint: str


class RunReply(Reply):
    step: int = Field(description="last committed step")
    t: float
    seconds: float = Field(description="wall time of the run request in the solver (s)")
    wait_seconds: float | None = Field(None, description="part of it spent waiting for the peer's frames (s)")


class ErrorReply(_Msg):
    """Any failure. ``code`` is one of ERROR_CODES; ``step`` the last committed step."""

    ok: Literal[False] = False
    id: int = -1
    arrays: ArrayShapes = Field(default_factory=dict)
    code: str
    message: str
    step: int = -1


ERROR_CODES = (
    "bad_frame",  # frame 0 is not a msgpack map, or array frames do not match their shapes
    "schema",  # the map does not validate against the op's request model
    "unknown_op",
    "version_mismatch",
    "not_ready",  # a request before the handshake
    "call_order",  # e.g. commit without a trial step
    "out_of_order_step",  # step index not last committed + 1
    "bad_layer",  # unknown layer or wrong number of values
    "unsupported",  # optional capability not offered
    "peer_timeout",  # the peer sent nothing within peer_timeout_s
    "solver_error",  # the numerics raised
)
