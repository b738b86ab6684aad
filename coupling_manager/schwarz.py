"""The Schwarz alternating coupling manager (paper Sect. 3.1, steps 1-7; SPEC "Coupled runs").

Two solvers, FE (left) and PD (right), each with one input layer (Dirichlet data) and one
output layer (the nodes that interpolate the other side's input layer). Per time step n -> n+1:

1. FE steps with a guess of its Gamma_2 data (the last converged values),
2. its displacements are interpolated (linearly) onto PD's Gamma_1,
3. PD steps with them,
4. PD's displacements are interpolated onto FE's Gamma_2,
5. FE steps again with them (next iteration),
6. until max |Gamma_2 data change| <= eps (absolute, or relative to max |Gamma_2 data|),
7. both commit.

Two ways to run it, one result:

* ``relay`` — the manager carries every iteration: one combined request per solver per
  iteration (set interface + step + get interface); Gauss-Seidel (FE then PD) or Jacobi (both at
  once); constant or Aitken under-relaxation; implicit (Newmark) FE. Every step's iterations and
  residual go to ``iterations.log``.
* ``peer`` — when both solvers are explicit (their output layers do not depend on this step's
  input data, ``explicit_interface``), the iteration reaches its fixed point in one exchange:
  the first sweep's outputs are already exact, the second sweep reproduces them bit for bit
  (SPEC: "reaches its fixed point in two sweeps and the sweep order does not matter"). The
  solvers then exchange their layers directly (PAIR sockets, one frame each way per step,
  both at once, i.e. Jacobi) and the manager only supervises in chunks of steps. This is the
  default for explicit runs; ``relay`` with eps = 0 gives bitwise the same fields (tested).
"""

from __future__ import annotations

import logging
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

from cases.loader import case_to_toml
from cases.schema import Case
from coupling_manager.endpoints import InprocEndpoint, SolverFailure, ZmqEndpoint
from coupling_manager.launch import Launched, start_solver, wait_ready
from coupling_manager.recording import Recorder
from coupling_manager.relaxation import make_relaxation
from protocols.solver_api import PROTOCOL_VERSION, SolverInfo
from protocols.wire import map_interface
from solvers.fe_bar import element_interpolation


class CouplingError(ValueError):
    """The two solvers cannot be coupled as configured (layout, dt, protocol); nothing was run."""


def _single_layer(info: SolverInfo, role: str) -> str:
    names = [n for n, li in info.layers.items() if li.role == role]
    if len(names) != 1:
        raise CouplingError(f"solver {info.name!r} must declare exactly one {role} layer for Schwarz coupling, it declares {names}")
    return names[0]


class SchwarzCoupling:
    """Drives one FE and one PD endpoint through the Schwarz iteration; records their output."""

    def __init__(self, case: Case, fe, pd, fe_info: SolverInfo, pd_info: SolverInfo, log: logging.Logger):
        self.case, self.fe, self.pd, self.log = case, fe, pd, log
        for info in (fe_info, pd_info):
            if info.protocol_version != PROTOCOL_VERSION:
                raise CouplingError(f"solver {info.name!r} speaks protocol {info.protocol_version}, the manager {PROTOCOL_VERSION}")
        self.substeps = sub = case.schwarz.fe_substeps
        if not math.isclose(fe_info.dt, sub * pd_info.dt, rel_tol=1e-12):
            raise CouplingError(
                f"time steps do not match: FE solver {fe_info.name!r} dt = {fe_info.dt:.6g} s, PD solver {pd_info.name!r} "
                f"dt = {pd_info.dt:.6g} s, expected FE dt = schwarz.fe_substeps ({sub}) x PD dt"
            )
        if not math.isclose(pd_info.dt, case.time.dt, rel_tol=1e-12):
            raise CouplingError(f"solvers use dt = {pd_info.dt:.6g} s but the case says time.dt = {case.time.dt:.6g} s")
        self.fe_in, self.fe_out = _single_layer(fe_info, "input"), _single_layer(fe_info, "output")
        self.pd_in, self.pd_out = _single_layer(pd_info, "input"), _single_layer(pd_info, "output")
        x_fe_in = np.asarray(fe_info.layers[self.fe_in].x)
        x_fe_out = np.asarray(fe_info.layers[self.fe_out].x)
        x_pd_in = np.asarray(pd_info.layers[self.pd_in].x)
        x_pd_out = np.asarray(pd_info.layers[self.pd_out].x)
        try:  # linear interpolation between non-matching grids
            self.w_fe = element_interpolation(x_pd_out, x_fe_in).toarray()  # FE Gamma_2 <- PD output layer
            self.w_pd = element_interpolation(x_fe_out, x_pd_in).toarray()  # PD Gamma_1 <- FE output layer
        except ValueError as err:
            raise CouplingError(f"interface layers do not overlap: {err}") from None
        self.zone = (float(x_pd_in.min()), float(x_fe_in.max()))
        self.explicit = fe_info.explicit_interface and pd_info.explicit_interface
        self.fe_info, self.pd_info = fe_info, pd_info
        self.rows: list[tuple[int, int, float, float]] = []  # step, iterations, residual, omega
        self.histories: list[list[dict]] = [[], []]
        self.rows_fetched = [0, 0]
        self.committed = 0

    # -- bookkeeping ---------------------------------------------------------------------------
    def endpoints(self):
        return (self.fe, self.pd)

    def fetch_history(self) -> None:
        """Pull the per-commit records the solvers made since the last fetch."""
        for k, ep in enumerate(self.endpoints()):
            h = ep.probe_history(self.rows_fetched[k])
            if len(h["t"]):
                self.histories[k].append(h)
                self.rows_fetched[k] += len(h["t"])

    def merged_histories(self) -> list[dict]:
        """Both solvers' records over the time both have reached (the last globally committed step).

        With subcycling the FE has one row per window: its energies are interpolated (linearly in
        time) onto the PD rows, so that energies can be summed over one time axis.
        """
        out = []
        for chunks in self.histories:
            if not chunks:
                out.append({"step": np.zeros(0, dtype=np.int64), "t": np.zeros(0), "probes": np.zeros((0, 0)), "kinetic": np.zeros(0), "strain": np.zeros(0)})
                continue
            out.append({k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]})
        if self.substeps > 1 and all(len(h["t"]) for h in out):
            fe_h, pd_h = out
            keep = pd_h["t"] <= fe_h["t"][-1] * (1 + 1e-12)
            pd_h = {k: v[keep] for k, v in pd_h.items()}
            fe_i = {"step": pd_h["step"], "t": pd_h["t"], "probes": np.zeros((pd_h["t"].size, fe_h["probes"].shape[1]))}
            for k in ("kinetic", "strain"):
                fe_i[k] = np.interp(pd_h["t"], fe_h["t"], fe_h[k])
            return [fe_i, pd_h]
        n = min(len(h["t"]) for h in out)
        return [{k: v[:n] for k, v in h.items()} for h in out]

    def _residual(self, r: np.ndarray, g_new: np.ndarray) -> float:
        """max |r| (m), or relative to max |g_new| with ``schwarz.convergence = 'relative'``."""
        res = float(np.max(np.abs(r))) if r.size else 0.0
        if self.case.schwarz.convergence == "relative":
            res /= max(float(np.max(np.abs(g_new))), 1e-300)
        return res

    # -- relay mode: the manager carries every iteration ------------------------------------------
    def run_relay(self, n_steps: int, rec: Recorder, progress=None, piggyback: bool = True) -> None:
        """Manager-carried iterations; ``piggyback``: both solvers accept ``commit_step`` in advance."""
        cfg = self.case.schwarz
        fe, pd = self.fe, self.pd
        relax = make_relaxation(cfg.relaxation, cfg.omega)
        # starting guesses: the committed layer values of each side
        f_out = fe.fields()["u"][self.fe_info.layers[self.fe_out].nodes]
        p_out = pd.fields()["u"][self.pd_info.layers[self.pd_out].nodes]
        g2 = map_interface(self.w_fe, p_out)
        g1 = map_interface(self.w_pd, f_out)
        jacobi = cfg.variant == "jacobi"
        nxt = rec.next_snapshot_step()
        last_fetch = time.monotonic()
        pending = None  # a converged step whose commit rides on the next step's first advance
        t_loop = time.perf_counter()
        for n in range(1, n_steps + 1):
            if n == 51 and hasattr(fe, "timeout_s"):  # size the request timeouts to the measured step time
                per_step = (time.perf_counter() - t_loop) / 50
                for ep in (fe, pd):
                    ep.timeout_s = min(ep.timeout_s, 2.0 + 100 * per_step)
            relax.reset()
            res = math.inf
            for k in range(1, cfg.max_iterations + 1):
                cs = pending if k == 1 else None
                if jacobi:
                    fe.advance_send(n, k, {self.fe_in: g2}, [self.fe_out], cs)
                    pd.advance_send(n, k, {self.pd_in: g1}, [self.pd_out], cs)
                    f_out = fe.advance_recv(n, k)[self.fe_out]
                    p_out = pd.advance_recv(n, k)[self.pd_out]
                    g_old = np.concatenate([g1, g2])
                    g_new = np.concatenate([map_interface(self.w_pd, f_out), map_interface(self.w_fe, p_out)])
                else:
                    fe.advance_send(n, k, {self.fe_in: g2}, [self.fe_out], cs)
                    f_out = fe.advance_recv(n, k)[self.fe_out]
                    g1 = map_interface(self.w_pd, f_out)
                    pd.advance_send(n, k, {self.pd_in: g1}, [self.pd_out], cs)
                    p_out = pd.advance_recv(n, k)[self.pd_out]
                    g_old, g_new = g2, map_interface(self.w_fe, p_out)
                if k == 1 and pending is not None:
                    self.committed = pending
                    pending = None
                r = g_new - g_old
                res = self._residual(r, g_new)
                if res <= cfg.eps:
                    break
                g = relax.update(g_old, r)
                if jacobi:
                    g1, g2 = g[: g1.size], g[g1.size :]
                else:
                    g2 = g
            else:
                raise SolverFailure(
                    "schwarz", f"no convergence after {cfg.max_iterations} iterations (residual {res:.3e} > eps = {cfg.eps:.3e})", n, cfg.max_iterations
                )
            self.rows.append((n, k, res, relax.omega))
            pending = n
            fetch = time.monotonic() - last_fetch > 0.5
            if not piggyback:
                self._commit_both(n)
                pending = None
            if pending is not None and (n == nxt or n == n_steps or fetch):  # fields and histories need it
                self._commit_both(n)
                pending = None
            if n == nxt:
                rec.grab(n)
                nxt = rec.next_snapshot_step()
            if fetch:
                self.fetch_history()
                last_fetch = time.monotonic()
            if progress is not None and n % 500 == 0:
                progress.update(500)
        self.fetch_history()

    def run_windows(self, n_steps: int, rec: Recorder, progress=None) -> None:
        """Subcycled Gauss-Seidel: one FE step of m = fe_substeps PD steps per time window.

        Per window: PD checkpoint; iterate { FE advances one step with the Gamma_2 guess at the
        window end; its output gives Gamma_1 at the window end, interpolated linearly in time from
        the window start for each PD substep; PD is restored to the checkpoint and advances and
        commits its m substeps; its output at the window end is the new Gamma_2 } until the
        Gamma_2 change is within eps; then FE commits. Snapshots are taken at the window end
        nearest their step.
        """
        cfg = self.case.schwarz
        fe, pd, msub = self.fe, self.pd, self.substeps
        relax = make_relaxation(cfg.relaxation, cfg.omega)
        g2 = map_interface(self.w_fe, pd.fields()["u"][self.pd_info.layers[self.pd_out].nodes])
        g1_start = map_interface(self.w_pd, fe.fields()["u"][self.fe_info.layers[self.fe_out].nodes])
        n_win = -(-n_steps // msub)
        nxt = rec.next_snapshot_step()
        for w in range(1, n_win + 1):
            first = (w - 1) * msub  # PD step at the window start
            pd.checkpoint(first)
            relax.reset()
            res = math.inf
            for k in range(1, cfg.max_iterations + 1):
                fe.advance_send(w, k, {self.fe_in: g2}, [self.fe_out])
                g1_end = map_interface(self.w_pd, fe.advance_recv(w, k)[self.fe_out])
                if k > 1:
                    pd.restore(first, k)
                for j in range(1, msub + 1):
                    g1 = g1_start + (j / msub) * (g1_end - g1_start)
                    pd.advance_send(first + j, k, {self.pd_in: g1}, [self.pd_out])
                    p_out = pd.advance_recv(first + j, k)[self.pd_out]
                    pd.commit_send(first + j, k)
                    pd.commit_recv(first + j)
                g_new = map_interface(self.w_fe, p_out)
                r = g_new - g2
                res = self._residual(r, g_new)
                if res <= cfg.eps:
                    break
                g2 = relax.update(g2, r)
            else:
                raise SolverFailure(
                    "schwarz", f"window {w}: no convergence after {cfg.max_iterations} iterations (residual {res:.3e} > eps = {cfg.eps:.3e})",
                    first + 1, cfg.max_iterations,
                )
            fe.commit_send(w)
            fe.commit_recv(w)
            g1_start = g1_end
            end = w * msub
            self.committed = end
            self.rows.append((end, k, res, relax.omega))
            while nxt is not None and nxt <= end:
                rec.grab(nxt, fields_step=end)
                nxt = rec.next_snapshot_step()
            if progress is not None:
                progress.update(msub)
        self.fetch_history()

    def _commit_both(self, n: int) -> None:
        self.fe.commit_send(n)
        self.pd.commit_send(n)
        self.fe.commit_recv(n)
        self.pd.commit_recv(n)
        self.committed = n

    # -- peer mode: the solvers exchange directly, the manager supervises in chunks ----------------
    def setup_peer(self, peer_timeout_s: float, peer_endpoint: str | None = None) -> None:
        """Direct FE<->PD link: PD binds (next to its own endpoint unless ``peer_endpoint``), FE connects."""
        fe, pd = self.fe, self.pd
        if isinstance(fe, ZmqEndpoint):
            host = pd.endpoint.split("://", 1)[1].rsplit(":", 1)[0]
            default = f"tcp://{host}:*" if pd.endpoint.startswith("tcp://") else pd.endpoint + ".peer"
            bound = pd.peer_bind(peer_endpoint or default)
            fe.peer_connect(bound)
            fe.peer_setup(self.fe_out, self.fe_in, self.w_fe, peer_timeout_s)
            pd.peer_setup(self.pd_out, self.pd_in, self.w_pd, peer_timeout_s)
            self.log.info("direct data path: PD bound %s, FE connected", bound)

    def _inproc_run(self, first: int, n: int) -> None:
        fe, pd = self.fe.solver, self.pd.solver
        split = self.fe.split and self.pd.split
        for step in range(first, first + n):
            if split:
                fe.predict()
                pd.predict()
                of, op = fe.trial_values(self.fe_out), pd.trial_values(self.pd_out)
                fe.interior()
                pd.interior()
                fe.set_interface(self.fe_in, map_interface(self.w_fe, op))
                pd.set_interface(self.pd_in, map_interface(self.w_pd, of))
                fe.correct()
                pd.correct()
            else:
                fe.step()
                pd.step()
                of, op = np.array(fe.get_interface(self.fe_out)), np.array(pd.get_interface(self.pd_out))
                fe.set_interface(self.fe_in, map_interface(self.w_fe, op))
                pd.set_interface(self.pd_in, map_interface(self.w_pd, of))
                fe.step()
                pd.step()
            fe.commit()
            pd.commit()

    def _wait_both(self, first: int, last: int, timeout_s: float) -> None:
        """Await both run replies; a dead or silent solver is reported as soon as it is seen."""
        pending = {0: self.fe, 1: self.pd}
        poller = zmq.Poller()
        for ep in pending.values():
            poller.register(ep.sock, zmq.POLLIN)
        deadline = time.monotonic() + timeout_s
        while pending:
            ready = dict(poller.poll(100))
            for k, ep in list(pending.items()):
                if ep.sock in ready:
                    try:
                        ep.run_recv(1.0)
                    except SolverFailure as err:
                        if "[peer_timeout]" in str(err):  # the other solver went silent: blame it
                            other = self.pd if ep is self.fe else self.fe
                            dead = other.process is not None and other.process.poll() is not None
                            what = f"process exited with code {other.process.returncode}" if dead else "stopped answering (hung?)"
                            raise SolverFailure(other.name, f"{what}: its peer {ep.name!r} reports: {err}", err.step or first, 1) from None
                        raise
                    del pending[k]
            for k, ep in pending.items():
                if ep.process is not None and ep.process.poll() is not None:
                    raise SolverFailure(ep.name, f"process exited with code {ep.process.returncode} while running steps {first}-{last}", first, 1)
            if pending and time.monotonic() > deadline:
                k, ep = next(iter(pending.items()))
                raise SolverFailure(ep.name, f"no reply within {timeout_s:.3g} s while running steps {first}-{last} (hung?)", first, 1)

    def run_peer(self, n_steps: int, rec: Recorder, progress=None, step_timeout_floor: float = 3.0) -> None:
        zmq_mode = isinstance(self.fe, ZmqEndpoint)
        n, chunk, per_step = 1, 64, None
        nxt = rec.next_snapshot_step()
        last_fetch = time.monotonic()
        while n <= n_steps:
            m = min(chunk, n_steps - n + 1)
            if nxt is not None and nxt >= n:
                m = min(m, nxt - n + 1)
            t0 = time.perf_counter()
            if zmq_mode:
                self.fe.run_send(n, m)
                self.pd.run_send(n, m)
                expected = (per_step or 1e-3) * m
                self._wait_both(n, n + m - 1, step_timeout_floor + 20 * expected)
            else:
                self._inproc_run(n, m)
            dt_wall = time.perf_counter() - t0
            per_step = dt_wall / m if per_step is None else 0.7 * per_step + 0.3 * dt_wall / m
            self.committed = n + m - 1
            self.rows.append((self.committed, 1, 0.0, 1.0))
            if self.committed == nxt:
                rec.grab(self.committed)
                nxt = rec.next_snapshot_step()
            if progress is not None:
                progress.update(m)
            n += m
            chunk = int(min(20000, max(16, 0.25 / max(per_step, 1e-7))))
            if zmq_mode and time.monotonic() - last_fetch > 0.5:
                self.fetch_history()  # a few ms; what a dying solver committed is kept
                last_fetch = time.monotonic()
        self.fetch_history()

    def iteration_log(self, mode: str) -> str:
        """preCICE-like per-step iteration log (one row per time step; per chunk in peer mode)."""
        lines = [f"# Schwarz iterations, mode {mode}; residual = max |change of Gamma data| ({self.case.schwarz.convergence})"]
        if mode == "peer":
            lines.append("# explicit solvers: one exchange per step is the fixed point; rows are chunks ending at TimeStep")
        lines.append(f"{'TimeStep':>10} {'Iterations':>10} {'Residual':>14} {'Omega':>8}")
        lines += [f"{n:>10d} {k:>10d} {r:>14.6e} {w:>8.4f}" for n, k, r, w in self.rows]
        return "\n".join(lines) + "\n"


def _open_endpoints(case: Case, options, workdir: Path, log: logging.Logger):
    """In-process solvers, processes started elsewhere, or processes launched here."""
    from solvers.factory import build_fe, build_pd

    launched: list[Launched] = []
    if not (options.fe_endpoint and options.pd_endpoint):
        from solvers.subdomains import schwarz_layout

        schwarz_layout(case)  # a bad layout is an input error: say so here, not from a child process
    if options.transport == "inproc" and not (options.fe_endpoint or options.pd_endpoint):
        return InprocEndpoint(build_fe(case, "schwarz"), "fe"), InprocEndpoint(build_pd(case, "schwarz"), "pd"), launched
    eps = {}
    case_path = workdir / "case.toml"
    case_path.write_text(case_to_toml(case))
    for kind, given in (("fe", options.fe_endpoint), ("pd", options.pd_endpoint)):
        if given:
            eps[kind] = ZmqEndpoint(given, kind)
    to_launch = [k for k in ("fe", "pd") if k not in eps]
    pin = options.extra.get("pin_cpus")  # e.g. {"fe": 0, "pd": 1}
    for kind in to_launch:  # start both before waiting for either: their imports overlap
        launched.append(start_solver(kind, case_path, kind, workdir, cpu=(pin or {}).get(kind)))
    try:
        for la in launched:
            wait_ready(la)
    except (RuntimeError, ValueError):
        for la in launched:
            la.stop(grace=0.0)
        raise
    for la in launched:
        eps[la.name] = ZmqEndpoint(la.endpoint, la.name, process=la.process)
        log.info("launched %s solver, pid %d, serving %s", la.name, la.process.pid, la.endpoint)
    return eps["fe"], eps["pd"], launched


def run_schwarz(case: Case, options, log: logging.Logger):
    """Run ``case`` with Schwarz coupling; returns (result arrays, extra metrics, zone, status, error)."""
    from coupling_manager.runner import Progress

    cfg = case.schwarz
    workdir = Path(tempfile.mkdtemp(prefix="pdfe-schwarz-"))
    launched: list[Launched] = []
    failed: set[str] = set()
    fe = pd = None
    t_setup = time.perf_counter()
    try:
        fe, pd, launched = _open_endpoints(case, options, workdir, log)
        try:
            (fi, fcaps), (pi, pcaps) = fe.hello(), pd.hello()
        except SolverFailure as err:
            raise CouplingError(f"handshake failed: {err}") from None
        coupling = SchwarzCoupling(case, fe, pd, fi, pi, log)
        forced = options.extra.get("schwarz_mode")
        peer_ok = coupling.explicit and "peer-explicit" in fcaps and "peer-explicit" in pcaps and cfg.fe_substeps == 1
        mode = forced or ("peer" if peer_ok and cfg.relaxation == "constant" and cfg.omega == 1.0 else "relay")
        if cfg.fe_substeps > 1:
            if "checkpoint" not in pcaps:
                raise CouplingError(f"schwarz.fe_substeps = {cfg.fe_substeps} needs a PD solver with capability 'checkpoint'")
            if cfg.variant != "gauss-seidel" or mode == "peer":
                raise CouplingError("schwarz.fe_substeps > 1 runs Gauss-Seidel windows through the manager: use variant 'gauss-seidel'")
            mode = "window"
        if mode == "peer" and not peer_ok:
            raise CouplingError("schwarz mode 'peer' needs two explicit solvers offering 'peer-explicit'")
        log.info(
            "Schwarz: FE %s (%d nodes, in %s, out %s), PD %s (%d nodes, in %s, out %s), mode %s, variant %s",
            fi.name, len(fi.x), coupling.fe_in, coupling.fe_out, pi.name, len(pi.x), coupling.pd_in, coupling.pd_out,
            mode, "jacobi (exact)" if mode == "peer" else cfg.variant,
        )
        if mode == "peer":
            # both solvers launched here share this host: a Unix socket is a little faster than TCP loopback
            local = f"ipc://{workdir}/peer.ipc" if len(launched) == 2 else None
            coupling.setup_peer(options.extra.get("peer_timeout_s", 3.0), options.extra.get("peer_endpoint", local))
        rec = Recorder(case, [fe, pd])
        setup_seconds = time.perf_counter() - t_setup
        bar = Progress(case.n_steps, f"{case.name}/schwarz", options.quiet)
        status, error = "ok", None
        t0 = time.perf_counter()
        try:
            if mode == "peer":
                coupling.run_peer(case.n_steps, rec, bar)
            elif mode == "window":
                coupling.run_windows(case.n_steps, rec, bar)
            else:
                coupling.run_relay(case.n_steps, rec, bar, piggyback="advance-commit" in fcaps and "advance-commit" in pcaps)
        except SolverFailure as err:
            status, error = "failed", str(err)
            failed.add(err.solver)
            log.error("%s", error)
            # the other solver is mid-run and would only answer after its peer timeout: stop
            # both now; the merged record ends at the last step both had reported (<= 0.5 s ago)
            failed.update(la.name for la in launched)
            for la in launched:
                la.stop(grace=0.0)
        except Exception as err:  # noqa: BLE001 - an in-process solver raised: keep what was committed
            status, error = "failed", f"{type(err).__name__} at step {coupling.committed + 1}: {err}"
            log.error("%s", error)
        finally:
            bar.close()
        loop_seconds = time.perf_counter() - t0
        res = rec.collect(coupling.merged_histories())
        iters = np.array([r[1] for r in coupling.rows]) if coupling.rows else np.zeros(1)
        extra = {
            "loop_seconds": loop_seconds,
            "setup_seconds": setup_seconds,
            "transport": fe.transport,
            "schwarz_mode": mode,
            "schwarz_variant": "jacobi (exact, one exchange per step)" if mode == "peer" else cfg.variant,
            "gamma1_layers": len(pi.layers[coupling.pd_in].nodes),
            "gamma2_layers": len(fi.layers[coupling.fe_in].nodes),
            "iterations_mean": float(iters.mean()),
            "iterations_max": int(iters.max()),
            "last_committed_step": int(coupling.committed),
            "_files": {"iterations.log": coupling.iteration_log(mode)},
            **{
                f"peer_{k}_{ep.name}": getattr(ep, f"{k}_seconds")
                for ep in (fe, pd) if isinstance(ep, ZmqEndpoint) and mode == "peer" for k in ("run", "wait")
            },
        }
        return res, extra, coupling.zone, status, error
    finally:
        for ep in (fe, pd):
            if isinstance(ep, ZmqEndpoint):
                if ep.name not in failed and any(la.name == ep.name for la in launched) and ep.process.poll() is None:
                    ep.shutdown(timeout_s=1.0)
                ep.close()
        for la in launched:
            la.stop(grace=0.0 if la.name in failed else 2.0)
