"""Solvers behind the lifecycle of :mod:`protocols.solver_api`: FE bar, PD bar, and the monolithic couplings."""
