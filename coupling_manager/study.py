"""Parameter studies: study files, expansion into runs, identity hashes, parallel execution.

A study file (``cases/studies/<name>.toml``) names a base case, a method and the axes to sweep::

    title = "Arlequin: penalty kappa"
    figure = "Fig. 11b"
    kind = "runs"                      # or "dispersion" (paper Fig. 1, no coupled runs)
    plot = "wave"                      # "tip" (case 1) or "wave" (case 2) overlay figures

    [base]
    case = "wave_propagation"
    method = "arlequin"
    set = ["time.t_end=1.2e-3"]        # section.key=value overrides, TOML syntax (as ``--set``)

    [[axis]]
    key = "arlequin.kappa"             # a case field, "method", or a list of fields swept together
    values = [1e4, 1e5, 1e6, 1e7]

    [reduced]                          # what CI runs (``--reduced``)
    set = ["geometry.L=1.0", "coupling.x_interface=0.75"]
    values = { "arlequin.kappa" = [1e4, 1e6] }   # per axis name: reduced values

Several axes form a Cartesian product. An axis whose ``key`` is a list sweeps those fields
together; each value is then a list of the same length (e.g. ``fe.dx``, ``pd.dx`` and
``arlequin.overlap_elements`` for a mesh study at fixed overlap width).

Each run goes to ``<study dir>/<label>/`` (a result directory, see ``coupling_manager.results``)
plus ``study_key.txt``: the sha256 of the resolved case TOML and the method. A run whose
directory holds the same key and a ``metrics.json`` (or ``refused.json``: the solver refused the
input, e.g. dt above its critical step) is not repeated. ``study.json`` in the study directory
lists every run with its axis values, status and metrics.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import time
import tomllib
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from cases.loader import CaseError, case_to_toml, load_case
from cases.schema import Case

STUDIES_DIR = Path(__file__).resolve().parent.parent / "cases" / "studies"
DEFAULT_ROOT = Path("results") / "studies"
DEFAULT_ROOT_REDUCED = Path("results") / "studies-reduced"
KEY_FILE = "study_key.txt"
REFUSED_FILE = "refused.json"
STUDY_VERSION = 1


# -- study files ---------------------------------------------------------------------------
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Base(_Strict):
    """The case every run starts from."""

    case: str = Field(description="built-in case name or TOML path")
    method: str = Field("pd", description="fe | pd | schwarz | arlequin | splice")
    set: list[str] = Field(default_factory=list, description="section.key=value overrides")


class Axis(_Strict):
    """One swept parameter (or several swept together)."""

    key: str | list[str]
    values: list[Any] = Field(min_length=1)
    name: str | None = Field(None, description="axis name (default: the key, or the keys joined by '+')")
    labels: list[str] | None = Field(None, description="labels of the values in run names and plots")

    @property
    def keys(self) -> list[str]:
        return [self.key] if isinstance(self.key, str) else list(self.key)

    @property
    def axis_name(self) -> str:
        return self.name or "+".join(self.keys)


class Reduced(_Strict):
    """The CI version: extra overrides and/or fewer axis values."""

    set: list[str] = Field(default_factory=list)
    values: dict[str, list[Any]] = Field(default_factory=dict, description="axis name -> reduced values")


class Study(_Strict):
    """A parsed study file (see the module docstring)."""

    name: str
    title: str = ""
    figure: str = Field("", description="the paper figure this study reproduces")
    description: str = ""
    kind: Literal["runs", "dispersion"] = "runs"
    plot: Literal["tip", "wave", "none"] = "none"
    metrics: list[str] = Field(default_factory=list, description="metrics to plot against the first numeric axis")
    base: Base | None = None
    axis: list[Axis] = Field(default_factory=list)
    reduced: Reduced = Field(default_factory=Reduced)
    dispersion: dict[str, Any] = Field(default_factory=dict, description="kind = 'dispersion': parameters")

    @field_validator("name")
    @classmethod
    def _name_ok(cls, v: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", v):
            raise ValueError(f"study name {v!r} may only contain letters, digits, '_', '-', '.'")
        return v


def list_studies() -> list[str]:
    """Names of the built-in studies (files ``cases/studies/*.toml``)."""
    return sorted(p.stem for p in STUDIES_DIR.glob("*.toml"))


def load_study(name_or_path: str | Path) -> Study:
    """Read and validate a study (built-in name or TOML path); raises :class:`CaseError` naming the field."""
    s = str(name_or_path)
    path = STUDIES_DIR / f"{s}.toml" if (STUDIES_DIR / f"{s}.toml").is_file() else Path(s)
    if not path.is_file() or path.suffix != ".toml":
        raise CaseError(f"study {s!r} not found: give a built-in study ({', '.join(list_studies())}) or a .toml file")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise CaseError(f"study {path}: not valid TOML: {err}") from None
    data.setdefault("name", path.stem)
    try:
        study = Study.model_validate(data)
    except ValidationError as err:
        lines = [f"invalid study {path}:"]
        for e in err.errors():
            loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
            msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
            val = e.get("input")
            shown = "" if e["type"] == "missing" or isinstance(val, dict) else f" = {val!r}"
            lines.append(f"  {loc}{shown}: {msg}")
        raise CaseError("\n".join(lines)) from None
    _check_structure(study, path)
    return study


def _check_structure(study: Study, path: Path) -> None:
    from coupling_manager.runner import METHODS

    where = f"study {study.name} ({path})"
    if study.kind == "runs" and study.base is None:
        raise CaseError(f"{where}: [base] is required for kind = 'runs'")
    if study.base is not None and study.base.method not in METHODS:
        raise CaseError(f"{where}: base.method = {study.base.method!r} is not a method; valid: {', '.join(METHODS)}")
    names = [a.axis_name for a in study.axis]
    for i, a in enumerate(study.axis):
        for k in a.keys:
            if k != "method" and "." not in k:
                raise CaseError(f"{where}: axis[{i}].key = {k!r}: expected 'method' or section.key (e.g. 'arlequin.kappa')")
        vals_list = [a.values] + ([study.reduced.values[a.axis_name]] if a.axis_name in study.reduced.values else [])
        for vals in vals_list:
            for v in vals:
                if len(a.keys) > 1 and (not isinstance(v, list) or len(v) != len(a.keys)):
                    raise CaseError(f"{where}: axis {a.axis_name!r} value {v!r}: expected a list of {len(a.keys)} values ({', '.join(a.keys)})")
                if "method" in a.keys:
                    m = v if len(a.keys) == 1 else v[a.keys.index("method")]
                    if m not in METHODS:
                        raise CaseError(f"{where}: axis {a.axis_name!r} value {m!r} is not a method; valid: {', '.join(METHODS)}")
        if a.labels is not None and len(a.labels) != len(a.values):
            raise CaseError(f"{where}: axis {a.axis_name!r}: {len(a.labels)} labels for {len(a.values)} values")
    for n in study.reduced.values:
        if n not in names:
            raise CaseError(f"{where}: reduced.values has axis {n!r}, which is not an axis; axes: {', '.join(names) or '(none)'}")


# -- expansion -------------------------------------------------------------------------------
def toml_value(v: Any) -> str:
    """A Python value in TOML syntax (the right-hand side of an override)."""
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, list):
        return "_".join(_fmt(x) for x in v)
    return str(v)


def _short(key: str) -> str:
    return key.rsplit(".", 1)[-1]


@dataclass
class RunPoint:
    """One run of a study: resolved case, method, axis values, run directory and identity key."""

    study: str
    label: str
    case: Case
    method: str
    params: dict[str, Any]
    overrides: list[str]
    out: Path
    key: str = ""
    cost: float = 0.0

    def __post_init__(self) -> None:
        self.key = run_key(self.case, self.method)
        self.cost = estimated_cost(self.case, self.method)


def run_key(case: Case, method: str) -> str:
    """sha256 of the resolved case TOML and the method: identifies 'the same run'."""
    text = f"{case_to_toml(case)}\n# method = {method}\n# study version = {STUDY_VERSION}\n"
    return hashlib.sha256(text.encode()).hexdigest()


def estimated_cost(case: Case, method: str) -> float:
    """Rough work of a run (steps x dofs) used to start the longest runs first."""
    L = case.geometry.L
    x_i = case.coupling.x_interface
    if method == "fe":
        dofs = L / case.fe_dx
    elif method == "pd":
        dofs = L / case.pd_dx
    else:
        dofs = x_i / case.fe_dx + (L - x_i) / case.pd_dx * (2.0 if method == "schwarz" else 1.0)
    return case.n_steps * dofs


def expand(study: Study, reduced: bool = False, root: Path | None = None) -> list[RunPoint]:
    """Every run of ``study`` (Cartesian product of its axes), validated; raises CaseError naming the axis value."""
    if study.kind != "runs":
        return []
    root = Path(root) if root is not None else (DEFAULT_ROOT_REDUCED if reduced else DEFAULT_ROOT)
    base = study.base
    common = list(base.set) + (list(study.reduced.set) if reduced else [])
    axes = study.axis
    value_lists = []
    for a in axes:
        vals = study.reduced.values.get(a.axis_name, a.values) if reduced else a.values
        labels = a.labels if (a.labels is not None and vals is a.values) else None
        value_lists.append([(v, labels[i] if labels else None) for i, v in enumerate(vals)])
    points: list[RunPoint] = []
    try:
        load_case(base.case, common)
    except CaseError as err:
        raise CaseError(f"study {study.name}: base case {base.case!r} with set = {common}: {err}") from None
    for combo in product(*value_lists) if axes else [()]:
        overrides = list(common)
        method = base.method
        params: dict[str, Any] = {}
        parts = []
        for a, (v, lab) in zip(axes, combo):
            vs = [v] if len(a.keys) == 1 else list(v)
            params[a.axis_name] = v
            parts.append(f"{_short(a.axis_name) if len(a.keys) == 1 else a.axis_name.split('+')[0].split('.')[0]}={lab or _fmt(v)}")
            for k, x in zip(a.keys, vs):
                if k == "method":
                    method = x
                else:
                    overrides.append(f"{k}={toml_value(x)}")
        try:
            case = load_case(base.case, overrides)
        except CaseError as err:
            shown = ", ".join(f"{a.axis_name} = {v!r}" for a, (v, _) in zip(axes, combo))
            raise CaseError(f"study {study.name}: axis value {shown}: {err}") from None
        label = re.sub(r"[^A-Za-z0-9_.+=-]", "_", "__".join(parts) or "run")
        points.append(RunPoint(study.name, label, case, method, params, overrides, root / study.name / label))
    return points


# -- execution --------------------------------------------------------------------------------
def is_done(p: RunPoint) -> bool:
    """True if ``p.out`` holds the results of exactly this resolved case and method."""
    kf = p.out / KEY_FILE
    if not kf.is_file() or kf.read_text().strip() != p.key:
        return False
    return (p.out / "metrics.json").is_file() or (p.out / REFUSED_FILE).is_file()


def _reference_path(case: Case, model: str) -> Path:
    from coupling_manager.runner import _cache_dir, reference_key

    return _cache_dir() / f"reference-{model}-{reference_key(case, model)}.npz"


def references_needed(p: RunPoint) -> list[str]:
    """The reference models ('pd', 'fe') the metrics of a coupled run compare against."""
    if p.method in ("fe", "pd"):
        return []
    return ["pd", "fe"] if p.case.loading.drive is not None else ["pd"]


def _task_reference(case: Case, model: str) -> dict:
    from coupling_manager.runner import reference_result

    t0 = time.perf_counter()
    reference_result(case, model)
    return {"kind": "reference", "model": model, "seconds": time.perf_counter() - t0}


def _task_run(p: RunPoint) -> dict:
    """Run one study point in a worker process; never raises (status ok | failed | refused)."""
    from coupling_manager.runner import RunFailed, RunOptions, run_case

    t0 = time.perf_counter()
    p.out.mkdir(parents=True, exist_ok=True)
    for stale in (KEY_FILE, REFUSED_FILE, "metrics.json"):
        (p.out / stale).unlink(missing_ok=True)
    status, error = "ok", None
    try:
        run_case(p.case, p.method, p.out, RunOptions(quiet=True, transport="inproc"))
    except RunFailed as err:
        status, error = "failed", str(err)
    except Exception as err:  # noqa: BLE001 - the solver refused this input (e.g. dt > dt_crit): a result too
        status, error = "refused", f"{type(err).__name__}: {err}"
        (p.out / "case.toml").write_text(case_to_toml(p.case))
        (p.out / REFUSED_FILE).write_text(json.dumps({"status": "refused", "error": error, "method": p.method}, indent=2) + "\n")
    (p.out / KEY_FILE).write_text(p.key + "\n")
    return {"kind": "run", "label": p.label, "status": status, "error": error, "seconds": time.perf_counter() - t0}


def point_record(p: RunPoint) -> dict:
    """Summary row of one run for ``study.json`` (reads its metrics or refusal)."""
    rec: dict[str, Any] = {"label": p.label, "method": p.method, "params": p.params, "dir": p.label, "overrides": p.overrides}
    if (p.out / "metrics.json").is_file():
        m = json.loads((p.out / "metrics.json").read_text())
        rec["status"] = m.get("status", "ok")
        rec["metrics"] = {k: v for k, v in m.items() if isinstance(v, (int, float, str)) or v is None}
    elif (p.out / REFUSED_FILE).is_file():
        r = json.loads((p.out / REFUSED_FILE).read_text())
        rec["status"], rec["error"], rec["metrics"] = "refused", r.get("error"), {}
    else:
        rec["status"], rec["metrics"] = "missing", {}
    return rec


@dataclass
class StudyRun:
    """What :func:`run_studies` did for one study."""

    study: Study
    points: list[RunPoint]
    out: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def run_studies(
    studies: list[Study], reduced: bool = False, root: Path | None = None, jobs: int | None = None, progress: bool = True
) -> list[StudyRun]:
    """Run every pending point of ``studies`` in one process pool with one progress bar.

    References needed by coupled runs are computed first (each once, cached in $PDFE_CACHE); a
    coupled run starts as soon as its references exist. Longest runs start first. Dispersion
    studies are computed in this process. Writes ``study.json`` per study; returns what ran.
    """
    root = Path(root) if root is not None else (DEFAULT_ROOT_REDUCED if reduced else DEFAULT_ROOT)
    jobs = max(1, jobs or os.cpu_count() or 1)
    t_start = time.perf_counter()
    plans = [StudyRun(s, expand(s, reduced, root), root / s.name) for s in studies]  # validates all first
    pending: list[RunPoint] = []
    seen: set[Path] = set()
    for plan in plans:
        for p in plan.points:
            if is_done(p) or p.out in seen:
                plan.skipped.append(p.label)
            else:
                seen.add(p.out)
                pending.append(p)
                plan.ran.append(p.label)
    refs: dict[Path, tuple[Case, str]] = {}
    needs: dict[int, set[Path]] = {}
    for i, p in enumerate(pending):
        needs[i] = set()
        for model in references_needed(p):
            path = _reference_path(p.case, model)
            if not path.is_file():
                refs.setdefault(path, (p.case, model))
                needs[i].add(path)
    bar = None
    if progress:
        from tqdm import tqdm

        n_skip = sum(len(pl.skipped) for pl in plans)
        bar = tqdm(total=len(pending) + len(refs), desc=f"studies ({n_skip} cached)" if len(plans) > 1 else f"{plans[0].study.name} ({n_skip} cached)" if plans else "study", unit="run")
    if pending:
        with ProcessPoolExecutor(max_workers=min(jobs, len(pending) + len(refs))) as pool:
            running: dict[Future, tuple[str, Any]] = {}
            for path, (case, model) in sorted(refs.items(), key=lambda kv: -estimated_cost(kv[1][0], kv[1][1])):
                running[pool.submit(_task_reference, case, model)] = ("ref", path)
            waiting = sorted(range(len(pending)), key=lambda i: -pending[i].cost)
            done_refs: set[Path] = set()

            def _submit_ready() -> None:
                for i in [i for i in waiting if needs[i] <= done_refs]:
                    waiting.remove(i)
                    running[pool.submit(_task_run, pending[i])] = ("run", i)

            _submit_ready()
            while running:
                finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in finished:
                    kind, what = running.pop(fut)
                    fut.result()  # a worker crash is a bug: let it surface
                    if kind == "ref":
                        done_refs.add(what)
                    if bar is not None:
                        bar.update(1)
                _submit_ready()
    if bar is not None:
        bar.close()
    for plan in plans:
        if plan.study.kind == "dispersion":
            t0 = time.perf_counter()
            run_dispersion(plan.study, plan.out)
            plan.ran.append(f"dispersion ({time.perf_counter() - t0:.1f} s)")
        write_summary(plan, reduced, time.perf_counter() - t_start)
    return plans


# -- dispersion (paper Fig. 1) ----------------------------------------------------------------
DISPERSION_DEFAULTS = {"E": 1e9, "rho": 7800.0, "A": 1e-6, "dx": 1e-3, "horizon_factor": 3.015, "n_nodes": 600, "dt": 2e-7, "steps": 4000,
                       "waves": [3, 6, 12, 20, 30, 45, 60, 80, 100, 130, 160, 200, 250, 290]}


def run_dispersion(study: Study, out: Path) -> dict[str, Any]:
    """Phase velocity v / c0 against k delta / 2 pi: paper eq. 27, the discrete PD and FE relations, and
    waves simulated on a periodic PD ring (``dispersion.npz`` in ``out``).

    The ring (``n_nodes`` nodes of spacing dx, m) starts from the superposition of travelling waves
    u = sum_k cos(k x - w_k t) with k = 2 pi m / (n dx) for each m in ``waves`` and w_k the discrete
    relation; on a periodic uniform grid the modes are exactly decoupled, so one run of the project's
    explicit integrator measures every k: the phase of each mode, atan2(u . sin kx, u . cos kx) = w t,
    is recorded every step, unwrapped and fitted by a line, whose slope is the simulated omega (rad/s).
    """
    from solvers import dispersion as D
    from solvers.linear_explicit import LinearExplicitSolver
    from solvers.pd_bar import pd_bar_matrices

    prm = {**DISPERSION_DEFAULTS, **study.dispersion}
    E, rho, A, dx = float(prm["E"]), float(prm["rho"]), float(prm["A"]), float(prm["dx"])
    n, dt, steps = int(prm["n_nodes"]), float(prm["dt"]), int(prm["steps"])
    delta = float(prm["horizon_factor"]) * dx
    c0 = math.sqrt(E / rho)
    import numpy as np

    waves = np.asarray(prm["waves"], dtype=int)
    if np.any(waves < 1) or np.any(2 * waves >= n):
        raise CaseError(f"study {study.name}: dispersion.waves = {prm['waves']} must lie in 1..{n // 2 - 1} (below Nyquist for n_nodes = {n})")
    # curves (no time stepping, no time-step correction)
    kd = np.linspace(1e-4, 2 * np.pi * 1.5, 600)  # k delta up to 3 pi (Nyquist of the grid is k dx = pi: k delta / 2 pi = 1.51)
    k = kd / delta
    v_eq27 = D.pd_phase_velocity_continuous(k, delta)
    v_pd = D.pd_omega_discrete(k, dx, delta, E, rho) / (k * c0)
    v_fe = D.fe_omega_discrete(k, dx, E, rho) / (k * c0)
    # simulated waves
    x = np.arange(n) * dx
    m, K = pd_bar_matrices(x, dx, E, A, rho, delta, True, periodic_length=n * dx)
    kw = 2 * np.pi * waves / (n * dx)
    w_time = D.central_difference_omega(D.pd_omega_discrete(kw, dx, delta, E, rho), dt)
    u0 = np.cos(np.outer(x, kw)).sum(axis=1)
    v0 = (w_time[None, :] * np.sin(np.outer(x, kw))).sum(axis=1)
    s = LinearExplicitSolver(kind="pd", name="ring", x=x, mass=m, stiffness=K, dt=dt, u0=u0, v0=v0)
    C, S = np.cos(np.outer(x, kw)), np.sin(np.outer(x, kw))
    ph = np.empty((steps + 1, kw.size))
    ph[0] = np.arctan2(u0 @ S, u0 @ C)
    for i in range(1, steps + 1):
        s.step()
        s.commit()
        u = s.u
        ph[i] = np.arctan2(u @ S, u @ C)
    t = np.arange(steps + 1) * dt
    ph = np.unwrap(ph, axis=0)
    w_meas = np.polyfit(t, ph, 1)[0]
    res = {
        "kdelta_over_2pi": kd / (2 * np.pi), "v_eq27": v_eq27, "v_pd_discrete": v_pd, "v_fe_discrete": v_fe,
        "sim_kdelta_over_2pi": kw * delta / (2 * np.pi), "sim_v": w_meas / (kw * c0),
        "sim_v_discrete": w_time / (kw * c0), "sim_v_eq27": D.pd_phase_velocity_continuous(kw, delta),
    }
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "dispersion.npz", "wb") as fh:
        np.savez(fh, **res)
    summary = {
        "max_rel_dev_sim_vs_discrete": float(np.max(np.abs(res["sim_v"] / res["sim_v_discrete"] - 1))),
        "case2_kdelta_over_2pi": 0.107,
        "case2_v_eq27": float(D.pd_phase_velocity_continuous(2 * np.pi * 0.107 / delta, delta)),
        "case2_v_pd_discrete": float(np.ravel(D.pd_omega_discrete(2 * np.pi * 0.107 / delta, dx, delta, E, rho))[0] / (2 * np.pi * 0.107 / delta * c0)),
        "params": {k2: v for k2, v in prm.items()},
    }
    (out / "dispersion.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def write_summary(plan: StudyRun, reduced: bool, wall: float) -> Path:
    """Write ``study.json`` (study metadata, every run's axis values, status and metrics)."""
    plan.out.mkdir(parents=True, exist_ok=True)
    s = plan.study
    data = {
        "name": s.name,
        "title": s.title,
        "figure": s.figure,
        "kind": s.kind,
        "plot": s.plot,
        "reduced": reduced,
        "axes": [{"name": a.axis_name, "keys": a.keys} for a in s.axis],
        "metrics_plotted": s.metrics,
        "base": s.base.model_dump() if s.base else None,
        "runs": [point_record(p) for p in plan.points],
        "ran": plan.ran,
        "skipped": plan.skipped,
        "wall_seconds_this_invocation": wall,
    }
    if s.kind == "dispersion":
        data["dispersion"] = s.dispersion
    path = plan.out / "study.json"
    path.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")
    return path


def _json_default(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)


def read_summary(study_dir: Path) -> dict:
    """Load ``study.json`` of a study directory."""
    return json.loads((Path(study_dir) / "study.json").read_text())
