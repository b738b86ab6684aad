"""Load, override, validate and write case files (TOML)."""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from pdfe.cases.bar import Case
from pdfe.cases.base import CaseBase
from pdfe.cases.errors import CaseError, format_validation_error, read_toml
from pdfe.cases.plate import PlateCase

__all__ = [
    "BUILTIN",
    "DEFAULT_CASE",
    "CaseError",
    "apply_overrides",
    "case_digest",
    "case_to_toml",
    "load_case",
    "validate_case",
]

CASES_DIR = Path(__file__).resolve().parent
BUILTIN = {
    n: CASES_DIR / f"{n}.toml"
    for n in (
        "free_vibration",
        "wave_propagation",
        "plate_wave",
        "plate_point_source",
        "crack_branching",
        "crack_branching_large",
        "crack_mode_I",
    )
}
DEFAULT_CASE = "wave_propagation"

#: fields that older versions wrote into case.toml and that no longer exist: dropped on load
#: (with a warning) so that old result directories still repeat; any other unknown key is an error
REMOVED_FIELDS = {
    (
        "schwarz",
        "fe_dt_factor",
    ): "a placeholder of version 0.1 that never had an effect; FE subcycling is schwarz.fe_substeps"
}


def resolve_case_path(case: str | Path | None) -> Path:
    """A built-in case name, a path to a TOML file, or a result directory holding ``case.toml``."""
    if case is None:
        return BUILTIN[DEFAULT_CASE]
    s = str(case)
    if s in BUILTIN:
        return BUILTIN[s]
    p = Path(s)
    if p.is_dir() and (p / "case.toml").is_file():
        return p / "case.toml"
    if p.is_file():
        return p
    import difflib

    near = difflib.get_close_matches(s, list(BUILTIN), n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    raise CaseError(
        f"case {s!r} not found: {hint}give a built-in case ({', '.join(sorted(BUILTIN))}), a .toml file or a "
        "result directory"
    )


def toml_value(v: Any) -> str:
    """A Python value in TOML syntax (the right-hand side of an override)."""
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value`` (value in TOML syntax; bare words are strings)."""
    if "=" not in text:
        raise CaseError(f"--set {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise CaseError(f"--set {text!r}: empty key")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return path, value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Return a copy of the raw case dict with ``--set`` overrides applied."""
    import copy

    data = copy.deepcopy(data)
    for text in overrides:
        path, value = parse_override(text)
        node = data
        for p in path[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise CaseError(f"--set {text!r}: '{p}' is a value, not a section")
            node = nxt
        node[path[-1]] = value
    return data


#: case.dim -> its schema; a bar's file may leave dim out (or give 1), and its resolved TOML has none
KINDS: dict[int, type[CaseBase]] = {1: Case, 2: PlateCase}


def validate_case(data: dict, source: str = "<dict>") -> CaseBase:
    """Validate a raw dict into the case kind its ``dim`` names (:data:`KINDS`: a :class:`Case`, a
    bar, without dim; a :class:`PlateCase` with ``dim = 2``), raising :class:`CaseError` with dotted paths."""
    dim = data.get("dim", 1)
    try:
        kind = KINDS.get(dim)
    except TypeError:  # a list or a table
        kind = None
    if kind is None:
        raise CaseError(f"invalid case {source}:\n  dim = {dim!r}: 1 (a bar; may be left out) or 2 (a plate)")
    try:
        fields = data if "dim" in kind.model_fields else {k: v for k, v in data.items() if k != "dim"}
        return kind.model_validate(fields)
    except ValidationError as err:
        raise CaseError(format_validation_error(err, f"case {source}")) from None


def load_case(case: str | Path | None = None, overrides: list[str] | dict[str, Any] | None = None) -> CaseBase:
    """Load a built-in or file case, apply overrides, validate.

    ``overrides``: ``["section.key=value", ...]`` (TOML values, as ``--set``) or
    ``{"section.key": value}``.
    """
    if isinstance(overrides, dict):
        overrides = [f"{k}={toml_value(v)}" for k, v in overrides.items()]
    path = resolve_case_path(case)
    data = read_toml(path, "case")
    for (sec, key), why in REMOVED_FIELDS.items():
        if isinstance(data.get(sec), dict) and key in data[sec]:
            del data[sec][key]
            import warnings

            warnings.warn(f"{path}: ignoring removed field {sec}.{key} ({why})", stacklevel=2)
    data = apply_overrides(data, overrides or [])
    source = str(path) + (f" with --set {' '.join(overrides)}" if overrides else "")
    check_metric_times(data, {".".join(parse_override(o)[0]) for o in overrides or []}, source)
    return validate_case(data, source)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def check_metric_times(data: dict, overridden: set[str], source: str) -> None:
    """Refuse a metric time outside the run [0, t_end] (s), naming both values: a tip window's centre
    (``metrics.tip_windows``) or ``metrics.reflection_time``. One that the case file holds while
    ``--set`` shortened ``time.t_end`` is not the user's mistake: it is dropped from ``data`` with a
    warning (a window is not measured; R is measured at t_end), so that the resolved case repeats.
    Values of the wrong type are left to the schema's message."""
    time_cfg, metrics = data.get("time"), data.get("metrics")
    t_end = _num(time_cfg.get("t_end")) if isinstance(time_cfg, dict) else None
    if t_end is None or t_end <= 0 or not isinstance(metrics, dict):
        return
    shortened, tol = "time.t_end" in overridden, t_end * 1e-12
    windows = metrics.get("tip_windows")
    items = [("metrics.reflection_time", metrics.get("reflection_time"))]
    if isinstance(windows, list):
        items += [(f"metrics.tip_windows[{k}]", tc) for k, tc in enumerate(windows)]
    dropped = []
    for name, value in items:
        v = _num(value)
        if v is None or -tol <= v <= t_end + tol:
            continue
        if shortened and name.split("[")[0] not in overridden and v > t_end:
            dropped.append((name, v))
            continue
        raise CaseError(
            f"invalid case {source}:\n  {name} = {v:g} s lies outside the run [0, time.t_end = {t_end:g} s]: "
            f"give a time within it, or a longer time.t_end"
        )
    if dropped:
        import warnings

        gone = {v for n, v in dropped if n != "metrics.reflection_time"}
        if isinstance(windows, list):
            metrics["tip_windows"] = [tc for tc in windows if _num(tc) not in gone]
        if any(n == "metrics.reflection_time" for n, _ in dropped):
            del metrics["reflection_time"]
        said = ", ".join(f"{n} = {v:g} s" for n, v in dropped)
        what = []
        if gone:
            what.append("its tip windows there are not measured")
        if any(n == "metrics.reflection_time" for n, _ in dropped):
            what.append("R is measured at t_end")
        verb = "lies" if len(dropped) == 1 else "lie"
        warnings.warn(
            f"{said} of {source.split(' with --set')[0]} {verb} beyond time.t_end = {t_end:g} s (--set): "
            f"dropped; {' and '.join(what)}",
            stacklevel=3,
        )


def case_to_toml(case: CaseBase) -> str:
    """The fully resolved case as TOML (``pdfe run DIR/case.toml`` repeats the run)."""
    data = case.model_dump(mode="json", exclude_none=True)
    return tomli_w.dumps(data)


def case_digest(case: CaseBase) -> str:
    """``pdfe-case:`` + sha256 (hex) of the resolved case TOML: what a built-in solver reports at the
    handshake, so the manager can tell that a solver was built from the very case it runs."""
    return "pdfe-case:" + hashlib.sha256(case_to_toml(case).encode()).hexdigest()
