"""Run a case with one method and write its result directory.

Methods: ``fe`` and ``pd`` (references), ``arlequin`` and ``splice`` (monolithic in-process
coupled solvers), ``schwarz`` (two solvers coupled by the Schwarz manager, in process or over
ZeroMQ). Every method ends in the same result directory, metrics and plots.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cases.schema import Case
from coupling_manager import metrics as M
from coupling_manager.recording import Recorder
from coupling_manager.results import write_result_dir
from protocols.solver_api import Solver

log = logging.getLogger("pdfe")

#: monolithic methods: name -> "module:function(case) -> Solver"
MONOLITHIC = {
    "fe": "solvers.factory:build_fe",
    "pd": "solvers.factory:build_pd",
    "arlequin": "solvers.arlequin:build_arlequin",
    "splice": "solvers.splice:build_splice",
}
METHODS = ("fe", "pd", "schwarz", "arlequin", "splice")


class RunFailed(RuntimeError):
    """A run stopped early; what was computed up to the last committed step has been written."""


def available_methods() -> list[str]:
    """Methods whose implementation is importable in this installation."""
    out = []
    for m in METHODS:
        target = "coupling_manager.schwarz:run_schwarz" if m == "schwarz" else MONOLITHIC[m]
        mod = target.split(":")[0]
        try:
            importlib.import_module(mod)
        except ImportError:
            continue
        out.append(m)
    return out


def default_method() -> str:
    """The best method available: the Schwarz coupling when present, else the PD reference."""
    return "schwarz" if "schwarz" in available_methods() else "pd"


def _load(target: str) -> Callable:
    mod, fn = target.split(":")
    return getattr(importlib.import_module(mod), fn)


def build_monolithic(case: Case, method: str) -> Solver:
    """Construct the solver of a monolithic method (validates dt, kappa, ...)."""
    if method not in MONOLITHIC:
        raise ValueError(f"method {method!r} is not a monolithic method; valid: {', '.join(MONOLITHIC)}")
    try:
        builder = _load(MONOLITHIC[method])
    except ImportError as err:
        raise ValueError(f"method {method!r} is not available in this installation ({err})") from None
    return builder(case)


class Progress:
    """A tqdm bar that appears only on runs longer than ~2 s (and never with ``quiet``)."""

    def __init__(self, total: int, desc: str, quiet: bool):
        self._bar = None
        if not quiet:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit="step", delay=2.0, mininterval=0.5, leave=False)

    def update(self, n: int) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def march(solver: Solver, n_steps: int, recorder: Recorder, progress: Progress | None = None) -> None:
    """Step and commit ``solver`` n_steps times, grabbing snapshots on the way."""
    step, commit = solver.step, solver.commit
    nxt = recorder.next_snapshot_step()
    chunk = 2000
    for n in range(1, n_steps + 1):
        step()
        commit()
        if n == nxt:
            recorder.grab(n)
            nxt = recorder.next_snapshot_step()
        if progress is not None and n % chunk == 0:
            progress.update(chunk)


def run_monolithic(case: Case, solver: Solver, quiet: bool = True, desc: str = "run") -> dict[str, np.ndarray]:
    """Integrate ``solver`` to t_end and return the result arrays (raises on failure)."""
    res, error = march_and_collect(case, solver, quiet, desc)
    if error is not None:
        raise error
    return res


def march_and_collect(
    case: Case, solver: Solver, quiet: bool = True, desc: str = "run"
) -> tuple[dict[str, np.ndarray], Exception | None]:
    """Integrate to t_end; on an exception return what was committed so far and the exception."""
    if hasattr(solver, "history"):
        solver.history.reserve(case.n_steps + 1)
    rec = Recorder(case, [solver])
    bar = Progress(case.n_steps, desc, quiet)
    error = None
    try:
        march(solver, case.n_steps, rec, bar)
    except Exception as err:  # noqa: BLE001 - reported by the caller, results kept
        error = err
    finally:
        bar.close()
    return rec.collect(), error


# -- references --------------------------------------------------------------------------
CACHE_VERSION = 1


def _cache_dir() -> Path:
    return Path(os.environ.get("PDFE_CACHE", Path.home() / ".cache" / "pdfe"))


def reference_key(case: Case, model: str) -> str:
    """Hash of everything the ``model`` reference of ``case`` depends on."""
    d = case.model_dump(mode="json", include={"material", "geometry", "loading", model, "time"})
    d["_model"], d["_v"] = model, CACHE_VERSION
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:20]


def _stable_reference_case(case: Case, dt_critical: float) -> Case:
    """``case`` with dt / k (k the smallest whole number that makes the explicit reference stable)
    and its snapshot times moved onto the case's own steps, so that every output and snapshot
    time of the coupled run (implicit, large dt) is also one of the reference's."""
    dt = case.time.dt
    k = math.ceil(dt / (0.95 * dt_critical))
    snaps = [round(ts / dt) * dt for ts in case.time.snapshot_times]
    log.info("reference: dt = %.6g s is above its critical step %.6g s: runs with dt / %d", dt, dt_critical, k)
    return case.model_copy(update={"time": case.time.model_copy(update={"dt": dt / k, "snapshot_times": snaps})})


def _cached(case: Case, model: str) -> tuple[Path, dict[str, np.ndarray] | None]:
    path = _cache_dir() / f"reference-{model}-{reference_key(case, model)}.npz"
    if path.is_file():
        with np.load(path) as z:
            return path, {k: z[k] for k in z.files}
    return path, None


def reference_result(case: Case, model: str) -> dict[str, np.ndarray]:
    """The FE or PD reference of ``case`` on the case's own grid (cached on disk), at the case's dt
    when that is stable for the explicit reference, else at an exact fraction of it.

    The solver is built (critical-dt eigenvalue included) only on a cache miss, and only once."""
    from solvers.stability import UnstableTimeStepError

    path, res = _cached(case, model)
    if res is not None:
        return res
    try:
        solver = build_monolithic(case, model)
    except UnstableTimeStepError as err:
        case = _stable_reference_case(case, err.dt_critical)
        path, res = _cached(case, model)
        if res is not None:
            return res
        solver = build_monolithic(case, model)
    res = run_monolithic(case, solver, quiet=True, desc=f"{model} reference")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **res)
    os.replace(tmp, path)
    return res


# -- metrics ------------------------------------------------------------------------------
def travelling_wave(case: Case, x: np.ndarray, t: float) -> np.ndarray:
    """Exact solution (m) before any reflection from x = 0: u = g(t - (L - x)/c), g the end drive."""
    d = case.loading.drive
    c = math.sqrt(case.material.E / case.material.rho)
    tau = t - (case.geometry.L - np.asarray(x)) / c
    g = d.amplitude * np.sin(d.omega * tau + d.phase) + d.offset
    return np.where(tau >= 0, g, 0.0)


def compute_metrics(case: Case, method: str, res: dict, zone: tuple[float, float] | None) -> dict:
    """SPEC metrics that apply to this case and method."""
    out: dict = {}
    t = res["t"]
    if case.loading.drive is None:  # free vibration
        out.update(M.energy_drift(res["energy"]))
        exact = M.tip_error(case, t, res["tip_u"], M.triangle_wave_tip(case, t))
        out.update({k.replace("tip_error", "tip_error_vs_exact"): v for k, v in exact.items()})
        if method not in ("fe", "pd"):
            ref = reference_result(case, "pd")
            out.update(M.tip_error(case, t, res["tip_u"], np.interp(t, ref["t"], ref["tip_u"])))
    else:
        c = math.sqrt(case.material.E / case.material.rho)
        t_back = case.geometry.L / c  # the wave reaches x = 0 at t = L/c
        for k, ts in enumerate(res["snapshot_t"]):
            if ts >= t_back:
                continue
            for model in ("fe", "pd"):
                if f"x_{model}" in res:
                    x = res[f"x_{model}"]
                    err = np.max(np.abs(res[f"snap_{model}"][k] - travelling_wave(case, x, ts)))
                    out[f"travelling_wave_error_{model}_t{ts:.3g}"] = float(err)
        if method not in ("fe", "pd") and zone is not None:
            fe_ref = reference_result(case, "fe") if "x_fe" in res else None
            out.update(M.wave_metrics(case, res, reference_result(case, "pd"), fe_ref, zone))
    if zone is not None:
        out["coupling_zone"] = [float(zone[0]), float(zone[1])]
    return out


# -- the whole run --------------------------------------------------------------------------
@dataclass
class RunOptions:
    """How to run: transport for Schwarz, endpoints of external solvers, progress.

    ``extra`` (Schwarz): ``schwarz_mode`` ('peer' | 'relay'), ``peer_timeout_s`` (s),
    ``peer_endpoint`` (where PD binds the direct link), ``pin_cpus`` ({'fe': 0, 'pd': 1}).
    """

    quiet: bool = False
    transport: str = "zmq"
    fe_endpoint: str | None = None
    pd_endpoint: str | None = None
    extra: dict = field(default_factory=dict)


def _log_handler() -> tuple[logging.Handler, io.StringIO]:
    buf = io.StringIO()
    h = logging.StreamHandler(buf)
    h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(h)
    log.setLevel(logging.INFO)
    return h, buf


def run_case(case: Case, method: str, out: Path, options: RunOptions | None = None) -> dict:
    """Run ``case`` with ``method`` and write the result directory ``out``; return metrics.

    Input errors (bad case values, unstable dt, bad coupling parameters) are raised before
    anything is written. A failure during time stepping writes everything up to the last
    committed step with ``status: failed`` and raises :class:`RunFailed`.
    """
    options = options or RunOptions()
    if method not in METHODS:
        raise ValueError(f"--method {method!r} is not valid; valid methods: {', '.join(METHODS)}")
    handler, buf = _log_handler()
    try:
        log.info("case %s, method %s, %d steps of dt = %.6g s to t_end = %.6g s", case.name, method, case.n_steps, case.time.dt, case.time.t_end)
        for sec, dx_adj in (("fe", case.fe_dx), ("pd", case.pd_dx)):
            given = getattr(case, sec).dx
            if abs(dx_adj - given) > 1e-12 * given:
                log.info("%s.dx adjusted from %.6g m to %.9g m so that L is a whole number of cells", sec, given, dx_adj)
        t0 = time.perf_counter()
        if method == "schwarz":
            from coupling_manager.schwarz import run_schwarz

            res, extra, zone, status, error = run_schwarz(case, options, log)
        else:
            solver = build_monolithic(case, method)  # input errors raise here, before any write
            info = solver.describe()
            log.info("solver %s: %d nodes, dt_critical = %.6g s", info.name, len(info.x), info.dt_critical)
            zone = getattr(solver, "coupling_zone", None)
            extra, status, error = {}, "ok", None
            t_start = time.perf_counter()
            res, err = march_and_collect(case, solver, options.quiet, desc=f"{case.name}/{method}")
            if err is not None:  # keep what was committed
                status, error = "failed", f"{type(err).__name__}: {err}"
                log.error("run failed: %s", error)
            extra["loop_seconds"] = time.perf_counter() - t_start
        wall = time.perf_counter() - t0
        metrics = {"case": case.name, "method": method, "status": status, "wall_seconds": wall, "steps": int(len(res["t"]) and round(res["t"][-1] / case.time.dt))}
        metrics["steps_per_second"] = metrics["steps"] / extra.get("loop_seconds", wall) if metrics["steps"] else 0.0
        files = extra.pop("_files", {})
        metrics.update(extra)
        if status == "ok":
            metrics.update(compute_metrics(case, method, res, zone))
        else:
            metrics["error"] = error
        log.info("done in %.3f s: %s", wall, {k: v for k, v in metrics.items() if isinstance(v, (int, float))})
        write_result_dir(Path(out), case, res, metrics, buf.getvalue(), files)
        if status != "ok":
            raise RunFailed(f"{error}; results up to the last committed step are in {out}")
        return metrics
    finally:
        log.removeHandler(handler)
