"""Benchmark cases (TOML files beside this module) and their validated schema."""

from cases.loader import BUILTIN, DEFAULT_CASE, CaseError, case_to_toml, load_case, validate_case
from cases.schema import Case

__all__ = ["BUILTIN", "DEFAULT_CASE", "Case", "CaseError", "case_to_toml", "load_case", "validate_case"]
