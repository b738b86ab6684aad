"""The result directory: ``result.npz``, ``metrics.json``, ``case.toml``, ``run.log`` (stable format).

``result.npz`` holds float64 arrays:

* ``t`` (s): every output step; ``tip_u`` (m): displacement at x = L over ``t``;
* ``energy``, ``energy_kinetic``, ``energy_strain`` (J) over ``t`` (sum over subdomains);
* ``snapshot_t`` (s): actual snapshot times (nearest step);
* per subdomain present (``fe``, ``pd``): ``x_<m>`` (m) node coordinates and ``snap_<m>`` (m),
  one row per snapshot time.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from cases.loader import case_to_toml
from cases.schema import Case

RESULT_FILES = ("result.npz", "metrics.json", "case.toml", "run.log")


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_result_dir(
    out: Path, case: Case, arrays: dict[str, np.ndarray], metrics: dict, log_text: str, extra_files: dict[str, str] | None = None
) -> None:
    """Write all four files (plus method-specific text files such as ``iterations.log``);
    each is written to a temporary name first, then renamed."""
    out.mkdir(parents=True, exist_ok=True)

    def _atomic(name: str, writer) -> None:
        tmp = out / f".{name}.tmp"
        writer(tmp)
        os.replace(tmp, out / name)

    def _npz(p: Path) -> None:
        with open(p, "wb") as fh:
            np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()})

    _atomic("result.npz", _npz)
    _atomic("case.toml", lambda p: p.write_text(case_to_toml(case)))
    _atomic("run.log", lambda p: p.write_text(log_text))
    for name, text in (extra_files or {}).items():
        _atomic(name, lambda p, text=text: p.write_text(text))
    _atomic("metrics.json", lambda p: p.write_text(json.dumps(_jsonable(metrics), indent=2, sort_keys=True) + "\n"))


def read_result(path: Path) -> dict[str, np.ndarray]:
    """Load ``result.npz`` of a result directory into a dict of arrays."""
    p = Path(path)
    with np.load(p / "result.npz" if p.is_dir() else p) as z:
        return {k: z[k] for k in z.files}


def read_metrics(path: Path) -> dict:
    """Load ``metrics.json`` of a result directory."""
    return json.loads((Path(path) / "metrics.json").read_text())
