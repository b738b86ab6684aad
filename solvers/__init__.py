"""Solvers behind the lifecycle of :mod:`protocols.lifecycle`: FE bar, PD bar, and the monolithic couplings."""

if __name__ != "pdfe.solvers":  # pragma: no cover - the folder is importable from a checkout's root
    raise ImportError(f"this folder is installed as pdfe.solvers: import pdfe.solvers, not {__name__}")
