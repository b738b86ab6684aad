"""Solver lifecycle (``solver_api``) and the ZeroMQ/msgpack wire protocol built on it."""

from protocols.solver_api import (
    PROTOCOL_VERSION,
    CallOrderError,
    LayerInfo,
    Solver,
    SolverInfo,
    SubdomainInfo,
)

__all__ = ["PROTOCOL_VERSION", "CallOrderError", "LayerInfo", "Solver", "SolverInfo", "SubdomainInfo"]
