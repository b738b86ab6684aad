"""Load, override, validate and write case files (TOML)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from cases.schema import Case

CASES_DIR = Path(__file__).resolve().parent
BUILTIN = {"free_vibration": CASES_DIR / "free_vibration.toml", "wave_propagation": CASES_DIR / "wave_propagation.toml"}
DEFAULT_CASE = "wave_propagation"

#: fields that older versions wrote into case.toml and that no longer exist: dropped on load
#: (with a warning) so that old result directories still repeat; any other unknown key is an error
REMOVED_FIELDS = {("schwarz", "fe_dt_factor"): "FE subcycling was never implemented"}


class CaseError(ValueError):
    """A case could not be read or validated; the message names each bad field and value."""


def _format_validation(err: ValidationError, source: str) -> str:
    lines = [f"invalid case {source}:"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-")) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            parent = loc.rsplit(".", 1)[0] if "." in loc else "(top level)"
            msg = f"unknown key (not a field of section '{parent}')"
        value = e.get("input")
        shown = "" if e["type"] == "missing" or isinstance(value, dict) else f" = {value!r}"
        lines.append(f"  {loc}{shown}: {msg}")
    return "\n".join(lines)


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
    raise CaseError(f"case {s!r} not found: give a built-in case ({', '.join(sorted(BUILTIN))}), a .toml file or a result directory")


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


def validate_case(data: dict, source: str = "<dict>") -> Case:
    """Validate a raw dict into a :class:`Case`, raising :class:`CaseError` with dotted paths."""
    try:
        return Case.model_validate(data)
    except ValidationError as err:
        raise CaseError(_format_validation(err, source)) from None


def load_case(case: str | Path | None = None, overrides: list[str] | None = None) -> Case:
    """Load a built-in or file case, apply ``section.key=value`` overrides, validate."""
    path = resolve_case_path(case)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise CaseError(f"{path}: not valid TOML: {err}") from None
    for (sec, key), why in REMOVED_FIELDS.items():
        if isinstance(data.get(sec), dict) and key in data[sec]:
            del data[sec][key]
            import warnings

            warnings.warn(f"{path}: ignoring removed field {sec}.{key} ({why})", stacklevel=2)
    data = apply_overrides(data, overrides or [])
    source = str(path) + (f" with --set {' '.join(overrides)}" if overrides else "")
    return validate_case(data, source)


def case_to_toml(case: Case) -> str:
    """The fully resolved case as TOML (``pdfe run DIR/case.toml`` repeats the run)."""
    data = case.model_dump(mode="json", exclude_none=True)
    return tomli_w.dumps(data)
