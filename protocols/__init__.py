"""Solver lifecycle (``solver_api``) and the ZeroMQ/msgpack wire protocol built on it."""

if __name__ != "pdfe.protocols":  # pragma: no cover - the folder is importable from a checkout's root
    raise ImportError(f"this folder is installed as pdfe.protocols: import pdfe.protocols, not {__name__}")

from pdfe.protocols.lifecycle import (
    PROTOCOL_VERSION,
    CallOrderError,
    LayerInfo,
    Solver,
    SolverInfo,
    SubdomainInfo,
)

__all__ = ["PROTOCOL_VERSION", "CallOrderError", "LayerInfo", "Solver", "SolverInfo", "SubdomainInfo"]
