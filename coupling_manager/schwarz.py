"""The Schwarz alternating coupling (paper Sect. 3.1, steps 1-7; SPEC "Coupled runs").

Two solvers, FE (left) and PD (right), each with one input layer (Dirichlet data) and one
output layer (the nodes that interpolate the other side's input layer). Per time step n -> n+1:

1. FE steps with a guess of its Gamma_2 data (the last converged values),
2. its displacements are interpolated (linearly) onto PD's Gamma_1,
3. PD steps with them,
4. PD's displacements are interpolated onto FE's Gamma_2,
5. FE steps again with them (next iteration),
6. until max |Gamma_2 data change| <= eps (absolute, or relative to max |Gamma_2 data|),
7. both commit.

:class:`Schwarz` runs it on any two endpoints (solver objects in process, or solver processes)
in one of three modes, chosen from what the solvers offer unless forced:

* ``relay`` — the manager carries every iteration: one combined request per solver per
  iteration (set interface + step + get interface); Gauss-Seidel (FE then PD) or Jacobi (both at
  once); constant or Aitken under-relaxation; implicit (Newmark) solvers. Every step's
  iterations and residual go to ``iterations.log``.
* ``window`` — FE subcycling (``schwarz.fe_substeps = m``): one FE step per m PD steps, each
  window iterated Gauss-Seidel with PD checkpoints.
* ``peer`` — both solvers explicit (their output layers do not depend on this step's input data,
  ``explicit_interface``): the iteration reaches its fixed point in one exchange (the second
  sweep reproduces the first bit for bit; SPEC), so the solvers exchange their layers directly,
  once per step, and the manager only supervises chunks of steps. ``relay`` with eps = 0 gives
  bitwise the same fields (tested).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from pdfe.cases.base import CaseBase
from pdfe.coupling_manager.crack_metrics import DamageAtInterface
from pdfe.coupling_manager.interface import CouplingError
from pdfe.coupling_manager.layouts import layout_of
from pdfe.coupling_manager.recording import (
    LogCapture,
    Progress,
    Recorder,
    RunControl,
    RunInterrupted,
    StepClock,
    empty_history,
)
from pdfe.coupling_manager.relaxation import make_relaxation
from pdfe.coupling_manager.runner import RunOutcome
from pdfe.coupling_manager.stability import (
    RunUnstable,
    first_unstable_row,
    initial_energy,
    keep_before,
    last_row_guard,
)
from pdfe.protocols.lifecycle import Solver, SolverInfo
from pdfe.protocols.transport.endpoint import Endpoint, InprocEndpoint, SolverFailure
from pdfe.protocols.transport.links import choose_direct, direct_possible, open_direct, open_relay
from pdfe.protocols.transport.options import TransportOptions
from pdfe.protocols.wire import map_interface


def _endpoint(s: Solver | Endpoint, name: str) -> Endpoint:
    return InprocEndpoint(s, name) if isinstance(s, Solver) else s


#: error codes of a shared-memory link's set-up after which a run set to 'auto' falls back to the socket path
SHM_SETUP_CODES = ("unsupported", "peer_gone", "peer_error", "peer_timeout")


class Schwarz:
    """Couple an FE and a PD solver by the Schwarz alternating iteration of ``case.schwarz``.

    ``fe``, ``pd``: :class:`~pdfe.protocols.lifecycle.Solver` objects (run in this process) or
    endpoints (:class:`~pdfe.protocols.transport.endpoint.Endpoint`, e.g. of solver processes).
    ``transport`` (:class:`~pdfe.protocols.transport.options.TransportOptions`, or a dict of its
    fields): ``mode`` 'auto' (peer when both are explicit and relaxation is off, window when
    subcycling, else relay) or one of them forced, and which links carry the data (the transport
    layer chooses them; :mod:`pdfe.protocols.transport.links`). :meth:`run` integrates to t_end and
    returns a :class:`~pdfe.coupling_manager.results.Result`, :meth:`loop` a
    :class:`~pdfe.coupling_manager.runner.RunOutcome`.
    """

    def __init__(
        self,
        fe: Solver | Endpoint,
        pd: Solver | Endpoint,
        case: CaseBase,
        *,
        transport: TransportOptions | dict | None = None,
        log: logging.Logger | None = None,
    ):
        opts = self.options = TransportOptions.of(transport)
        mode = opts.mode
        self.case, self.log = case, log or logging.getLogger("pdfe")
        self.case0 = case  # the case as given (an adaptive run's moves change self.case: the band's x_Ib)
        self.fe, self.pd = _endpoint(fe, "fe"), _endpoint(pd, "pd")
        self.peer_timeout_s = opts.peer_timeout_s
        self.fe_info, fcaps = self.fe.hello() if self.fe.info is None else (self.fe.info, self.fe.capabilities)
        self.pd_info, pcaps = self.pd.hello() if self.pd.info is None else (self.pd.info, self.pd.capabilities)
        self.ifc = layout_of(case).couple(case, self.fe_info, self.pd_info)
        self.mode = self._choose_mode(mode, fcaps, pcaps)
        self.piggyback = "advance-commit" in fcaps and "advance-commit" in pcaps
        self.rows: list[tuple[int, int, float, float]] = []  # step, iterations, residual, omega
        self.histories: list[list[dict]] = [[], []]
        self.rows_fetched = [0, 0]
        self.committed = 0
        self.failed: SolverFailure | None = None
        self.vars: dict[str, np.ndarray] = {}  # the iteration's state between steps (a checkpoint keeps it)
        self._peer_wait = opts.peer_timeout_s
        self._resume = None
        self._infos_at = None  # an adaptive resume: the solvers' descriptions at a step (adaptive_restart.infos_at)
        self.link = None
        self.relay_link = None
        self.adapter = None  # schwarz.adaptive: the band's move (coupling_manager.adaptive.Adapter), set by loop
        if getattr(case.schwarz, "adaptive", False) and self.mode != "peer":
            raise CouplingError(
                f"schwarz.adaptive = true runs in mode 'peer' (the direct data path, set up again after each move), "
                f"but this run chooses {self.mode!r}: two explicit solvers, relaxation 'constant' with omega = 1, "
                "no fe_substeps and transport mode auto or peer"
            )
        try:  # refused here, before anything runs, when the forced link cannot be had
            if self.mode == "peer":
                self.link = choose_direct(self.fe, self.pd, opts.peer_link)
            else:
                self.relay_link = open_relay(self.endpoints, opts.relay_link)
        except ValueError as err:
            raise CouplingError(str(err)) from None

    def _choose_mode(self, mode: str, fcaps: frozenset[str], pcaps: frozenset[str]) -> str:
        cfg = self.case.schwarz
        explicit = self.fe_info.explicit_interface and self.pd_info.explicit_interface
        peer_ok = (
            explicit and "peer-explicit" in fcaps and "peer-explicit" in pcaps and direct_possible(self.fe, self.pd)
        )
        if cfg.fe_substeps > 1:
            if "checkpoint" not in pcaps:
                raise CouplingError(
                    f"schwarz.fe_substeps = {cfg.fe_substeps} needs a PD solver with capability 'checkpoint'"
                )
            if cfg.variant != "gauss-seidel" or mode not in ("auto", "window"):
                raise CouplingError(
                    "schwarz.fe_substeps > 1 runs Gauss-Seidel windows through the manager: "
                    "use variant 'gauss-seidel' and mode auto"
                )
            return "window"
        if mode == "window":
            raise CouplingError("schwarz mode 'window' is for FE subcycling: set schwarz.fe_substeps > 1")
        if mode == "peer" and not peer_ok:
            raise CouplingError(
                "schwarz mode 'peer' needs two explicit solvers offering 'peer-explicit' that a link can join "
                "(both in process or both solver processes)"
            )
        if mode == "auto":
            return "peer" if peer_ok and cfg.relaxation == "constant" and cfg.omega == 1.0 else "relay"
        return mode

    # -- bookkeeping ---------------------------------------------------------------------------
    @property
    def endpoints(self) -> tuple[Endpoint, Endpoint]:
        return (self.fe, self.pd)

    def add_history(self, k: int, h: dict[str, np.ndarray]) -> None:
        """Keep solver ``k``'s rows from ``rows_fetched[k]`` on (row r records step r;
        rows already held are skipped)."""
        if not len(h["t"]):
            return
        skip = self.rows_fetched[k] - int(h["step"][0])
        if skip < 0:
            raise RuntimeError(
                f"history of solver {self.endpoints[k].name!r} starts at step {int(h['step'][0])}, "
                f"but rows up to {self.rows_fetched[k] - 1} only are held"
            )
        if len(h["t"]) > skip:
            self.histories[k].append({key: v[skip:] for key, v in h.items()})
            self.rows_fetched[k] += len(h["t"]) - skip

    def drain(self) -> None:
        """Keep the history rows that came with the solvers' replies."""
        for k, ep in enumerate(self.endpoints):
            for rows in ep.take_rows():
                self.add_history(k, rows)

    def fetch_history(self, timeout_s: float | None = None) -> None:
        """Pull the per-commit records the solvers made since the last fetch."""
        self.drain()
        for k, ep in enumerate(self.endpoints):
            h = ep.probe_history(self.rows_fetched[k], timeout_s)
            self.add_history(k, h)

    def history_of(self, k: int) -> dict[str, np.ndarray]:
        """Solver ``k``'s rows so far, in one dict."""
        chunks = self.histories[k]
        return {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]} if chunks else empty_history()

    def merged_histories(self) -> list[dict]:
        """Both solvers' records over the time both have reached (the last globally committed step).

        With subcycling the FE has one row per window: its energies are interpolated (linearly in
        time) onto the PD rows, so that energies can be summed over one time axis.
        """
        out = [self.history_of(0), self.history_of(1)]
        if self.case.schwarz.fe_substeps > 1 and all(len(h["t"]) for h in out):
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

    def _layer_values(self, ep: Endpoint, info: SolverInfo, layer: str) -> np.ndarray:
        """The committed values of an output layer: displacements (m) from the fields; a force
        layer's start value is zero (a junction that exchanges forces starts from rest)."""
        nodes = np.asarray(info.layers[layer].nodes)
        if getattr(info.layers[layer], "quantity", "displacement") == "force":
            return np.zeros((nodes.size, info.dim))
        return ep.fields()["u"][nodes]

    def _own_step(self, k: int, step: int) -> int:
        """Solver ``k``'s own step index at PD step ``step`` (the FE steps once per window when subcycling)."""
        return step // self.case.schwarz.fe_substeps if k == 0 else step

    # -- relay mode: the manager carries every iteration ------------------------------------------
    def _sweep(
        self, n: int, k: int, g1: np.ndarray, g2: np.ndarray, cs: int | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One Gauss-Seidel or Jacobi sweep: returns (g1, g2, g_old, g_new) with the new interface data."""
        fe, pd, f = self.fe, self.pd, self.ifc
        if self.case.schwarz.variant == "jacobi":
            fe.advance_send(n, k, {f.fe_in: g2}, [f.fe_out], cs)
            pd.advance_send(n, k, {f.pd_in: g1}, [f.pd_out], cs)
            f_out = fe.advance_recv(n, k)[f.fe_out]
            p_out = pd.advance_recv(n, k)[f.pd_out]
            g_old = np.concatenate([g1, g2])
            return g1, g2, g_old, np.concatenate([map_interface(f.w_pd, f_out), map_interface(f.w_fe, p_out)])
        fe.advance_send(n, k, {f.fe_in: g2}, [f.fe_out], cs)
        f_out = fe.advance_recv(n, k)[f.fe_out]
        g1 = map_interface(f.w_pd, f_out)
        pd.advance_send(n, k, {f.pd_in: g1}, [f.pd_out], cs)
        p_out = pd.advance_recv(n, k)[f.pd_out]
        return g1, g2, g2, map_interface(f.w_fe, p_out)

    def _start_values(self, names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
        """The first Gamma guesses: from the committed layers, or the resumed manager state."""
        if names[0] in self.vars:
            return self.vars[names[0]], self.vars[names[1]]
        f = self.ifc
        g_a = map_interface(f.w_pd, self._layer_values(self.fe, self.fe_info, f.fe_out))  # Gamma_1 data
        g_b = map_interface(f.w_fe, self._layer_values(self.pd, self.pd_info, f.pd_out))  # Gamma_2 data
        return g_a, g_b

    def _relay(self, clock: StepClock) -> None:
        """Manager-carried iterations; the commit rides on the next step's first advance when both offer it."""
        cfg = self.case.schwarz
        relax = make_relaxation(cfg.relaxation, cfg.omega)
        g1, g2 = self._start_values(("g1", "g2"))
        pending = None  # a converged step whose commit rides on the next step's first advance
        t_loop, first = time.perf_counter(), clock.committed + 1
        for n in range(first, clock.n_steps + 1):
            relax.reset()
            res = math.inf
            for k in range(1, cfg.max_iterations + 1):
                g1, g2, g_old, g_new = self._sweep(n, k, g1, g2, pending if k == 1 else None)
                if k == 1 and pending is not None:
                    self.committed, pending = pending, None
                r = g_new - g_old
                res = self._residual(r, g_new)
                if res <= cfg.eps:
                    break
                g = relax.update(g_old.ravel(), r.ravel()).reshape(g_old.shape)
                if cfg.variant == "jacobi":
                    g1, g2 = g[: g1.shape[0]], g[g1.shape[0] :]
                else:
                    g2 = g
            else:
                raise SolverFailure(
                    "schwarz",
                    f"no convergence after {cfg.max_iterations} iterations (residual {res:.3e} > eps = {cfg.eps:.3e})",
                    n,
                    cfg.max_iterations,
                    "advance",
                    "no_convergence",
                )
            self.rows.append((n, k, res, relax.omega))
            self.vars = {"g1": g1, "g2": g2}
            if n - first == 20:  # size every wait to the measured step time from now on
                for ep in self.endpoints:
                    ep.set_step_time((time.perf_counter() - t_loop) / 21)
            if not self.piggyback or clock.due(n) or n == clock.n_steps:  # snapshots, checkpoints need it
                self._commit_both(n)
                self.drain()
                clock.advanced(n)
            else:
                pending = n
                self.drain()
                clock.advanced(n - 1, settled=False)
        self.fetch_history()

    def _commit_both(self, n: int) -> None:
        self.fe.commit_send(n)
        self.pd.commit_send(n)
        self.fe.commit_recv(n)
        self.pd.commit_recv(n)
        self.committed = n

    # -- window mode: FE subcycling ---------------------------------------------------------------
    def _windows(self, clock: StepClock) -> None:
        """Subcycled Gauss-Seidel: one FE step of m = fe_substeps PD steps per time window.

        Per window: PD checkpoint; iterate { FE advances one step with the Gamma_2 guess at the
        window end; its output gives Gamma_1 at the window end, interpolated linearly in time from
        the window start for each PD substep; PD is restored to the checkpoint and advances and
        commits its m substeps; its output at the window end is the new Gamma_2 } until the
        Gamma_2 change is within eps; then FE commits. Snapshots are taken at the window end
        nearest their step.
        """
        cfg, f = self.case.schwarz, self.ifc
        fe, pd, msub = self.fe, self.pd, cfg.fe_substeps
        relax = make_relaxation(cfg.relaxation, cfg.omega)
        g1_start, g2 = self._start_values(("g1_start", "g2"))
        for w in range(clock.committed // msub + 1, -(-clock.n_steps // msub) + 1):
            first = (w - 1) * msub  # PD step at the window start
            pd.checkpoint(first)
            relax.reset()
            res = math.inf
            for k in range(1, cfg.max_iterations + 1):
                fe.advance_send(w, k, {f.fe_in: g2}, [f.fe_out])
                g1_end = map_interface(f.w_pd, fe.advance_recv(w, k)[f.fe_out])
                if k > 1:
                    pd.restore(first, k)
                for j in range(1, msub + 1):
                    g1 = g1_start + (j / msub) * (g1_end - g1_start)
                    pd.advance_send(first + j, k, {f.pd_in: g1}, [f.pd_out])
                    p_out = pd.advance_recv(first + j, k)[f.pd_out]
                    pd.commit_send(first + j, k)
                    pd.commit_recv(first + j)
                g_new = map_interface(f.w_fe, p_out)
                r = g_new - g2
                res = self._residual(r, g_new)
                if res <= cfg.eps:
                    break
                g2 = relax.update(g2.ravel(), r.ravel()).reshape(g2.shape)
                self._forget_rows(1, first + 1)  # the restored substeps' rows are replaced by the next iteration's
            else:
                raise SolverFailure(
                    "schwarz",
                    f"window {w}: no convergence after {cfg.max_iterations} iterations "
                    f"(residual {res:.3e} > eps = {cfg.eps:.3e})",
                    first + 1,
                    cfg.max_iterations,
                    "advance",
                    "no_convergence",
                )
            fe.commit_send(w)
            fe.commit_recv(w)
            g1_start = g1_end
            end = w * msub
            self.committed = end
            self.rows.append((end, k, res, relax.omega))
            self.vars = {"g1_start": g1_start, "g2": g2}
            self.drain()
            clock.advanced(end, fields_step=end)
        self.fetch_history()

    def _forget_rows(self, k: int, step: int) -> None:
        """Drop solver ``k``'s rows from ``step`` on (a restored window is recomputed)."""
        self.drain()
        kept = []
        for chunk in self.histories[k]:
            keep = chunk["step"] < step
            if keep.any():
                kept.append({key: v[keep] for key, v in chunk.items()})
        # one chunk: a window's restore would otherwise rescan every row chunk streamed so far (quadratic in steps)
        merged = [{key: np.concatenate([c[key] for c in kept]) for key in kept[0]}] if len(kept) > 1 else kept
        self.histories[k] = merged
        self.rows_fetched[k] = min(self.rows_fetched[k], step)
        self.endpoints[k].take_rows()

    # -- peer mode: the solvers exchange directly, the manager supervises in chunks ----------------
    def _direct_cfgs(self) -> tuple[tuple, tuple]:
        """The direct path's configurations (send layer, receive layer, weights, the peer's send layer's shape)."""
        f = self.ifc
        fe_shape = (len(self.fe_info.layers[f.fe_out].nodes), self.fe_info.dim)
        pd_shape = (len(self.pd_info.layers[f.pd_out].nodes), self.pd_info.dim)
        return (f.fe_out, f.fe_in, f.w_fe, pd_shape), (f.pd_out, f.pd_in, f.w_pd, fe_shape)

    def _direct(self, clock: StepClock) -> dict[str, float]:
        adapt = self.adapter
        if adapt is not None and self._resume is not None:  # a restart file of step n precedes that step's check
            adapt.check(self.committed)
        cfgs = self._direct_cfgs()
        try:
            path = open_direct(self.link, self.fe, self.pd, *cfgs, self.options)
        except SolverFailure as err:
            # shared memory chosen by 'auto' and refused or not joinable (no segment, a name taken, a wake-up
            # socket that takes no connection): the socket path on this host carries the run instead
            if self.link != "shm" or self.options.peer_link != "auto" or err.code not in SHM_SETUP_CODES:
                raise
            self.log.warning("the shared-memory link could not be set up (%s): the direct path uses ipc", err)
            self.link = "ipc"
            path = open_direct(self.link, self.fe, self.pd, *cfgs, self.options)
        self.log.info("direct data path open (%s link, %s)", path.link, path.endpoint)
        # the first chunk is short and generously timed (a step's cost is unknown until measured:
        # a large plate under load takes tens of ms); from then on waits follow the measured step time
        n, chunk, per_step = clock.committed + 1, 4, None
        while n <= clock.n_steps:
            m = clock.limit(n, chunk)
            if adapt is not None:
                m = adapt.limit(n, m)
            t0 = time.perf_counter()
            rows = path.run(n, m, 2.0 + 20 * per_step * m if per_step else 10.0 + 1.0 * m)
            dt_wall = time.perf_counter() - t0
            per_step = dt_wall / m if per_step is None else 0.7 * per_step + 0.3 * dt_wall / m
            path.set_step_time(per_step)  # a silent peer is noticed after ~100 step times, a hung solver after ~50
            self._peer_wait = max(path.peer_wait_s, 0.0) or self._peer_wait
            for k, h in enumerate(rows or ()):  # history rows streamed with the chunk replies
                self.add_history(k, h)
            self.committed = n + m - 1
            self.rows.append((self.committed, 1, 0.0, 1.0))
            clock.advanced(self.committed)
            n += m
            chunk = int(min(20000, max(16, 0.25 / max(per_step, 1e-7))))
            if adapt is not None and adapt.check(self.committed):  # the band moved: the path for the new layers
                cfgs = self._direct_cfgs()
                if hasattr(path, "reconfigure"):  # solver processes: peer_setup again on the open link
                    path.reconfigure(*cfgs)
                else:
                    path = open_direct(self.link, self.fe, self.pd, *cfgs, self.options)
        self.fetch_history()  # in process the rows are read at the end
        return path.stats()

    # -- checkpoints and failures -------------------------------------------------------------------
    def _write_checkpoint(self, out, rec: Recorder):
        from pdfe.cases.loader import case_digest
        from pdfe.coupling_manager import checkpoint as ckpt

        def write(step: int) -> None:
            self.fetch_history()
            states = [ep.state_get(self._own_step(k, step)) for k, ep in enumerate(self.endpoints)]
            meta = {
                "method": "schwarz",
                "mode": self.mode,
                "step": step,
                "case_digest": case_digest(self.case0),
                "solvers": 2,
            }
            manager = dict(self.vars)
            if self.adapter is not None:  # the moves so far (adaptive_restart: a resumed run replays them)
                from pdfe.coupling_manager.adaptive_restart import restart_state

                more, arrays = restart_state(self.adapter)
                meta.update(more)
                manager.update(arrays)
            hist = [self.history_of(0), self.history_of(1)]
            ckpt.save(
                out,
                ckpt.Checkpoint(
                    meta,
                    states,
                    hist,
                    rec.snaps,
                    rec.actual,
                    manager,
                    np.array(self.rows, dtype=float),
                    rec.extra_state(),
                ),
            )

        return write

    def resume_from(self, cp) -> None:
        """Bring both solvers to the checkpoint's state and the manager to its iteration state."""
        if cp.meta.get("mode") != self.mode:
            raise CouplingError(
                f"the checkpoint was written in mode {cp.meta.get('mode')!r}, this run chooses {self.mode!r}: "
                "give the same options"
            )
        if getattr(self.case.schwarz, "adaptive", False):  # the recorded moves replayed, then the states set
            from pdfe.coupling_manager import adaptive_restart as ar
            from pdfe.coupling_manager.adaptive import Adapter

            moves = ar.moves_of(cp, self.case0)
            self.adapter = Adapter(self, None)  # its start (the initial damage) from the fresh solvers' step 0
            self._infos_at = ar.infos_at(ar.replay(self, moves))
            ar.check_states(self, cp)
            ar.restore(self.adapter, cp, moves)
        for k, ep in enumerate(self.endpoints):
            ep.state_set(self._own_step(k, cp.step), cp.states[k])
            self.histories[k] = [cp.histories[k]]
            self.rows_fetched[k] = int(cp.histories[k]["step"][-1]) + 1
            ep.take_rows()
        self.vars = {k: v for k, v in cp.manager.items() if not k.startswith("adapt/")}
        self.rows = [(int(a), int(b), float(c), float(d)) for a, b, c, d in cp.iterations]
        self.committed = cp.step
        self._resume = cp

    def _settle(self, err: SolverFailure) -> dict:
        """After a failure: fetch what every live solver committed; each solver's progress."""
        self.drain()
        wait = self._peer_wait + 1.0  # a live solver may first have to give up waiting for its dead peer
        gone = []
        for k, ep in enumerate(self.endpoints):
            lost = ep.alive() is not None or (err.solver == ep.name and err.code in ("died", "timeout"))
            if not lost:
                try:
                    self.fetch_one(k, timeout_s=wait)
                except SolverFailure as e2:
                    lost = True
                    self.log.warning("could not read the history of %r after the failure: %s", ep.name, e2)
            gone.append(lost)
        if self.mode == "peer":  # a lost solver's rows, as its live peer received them with its frames
            for k in (0, 1):
                if gone[k] and not gone[1 - k]:
                    try:
                        self.add_history(k, self.endpoints[1 - k].probe_history(self.rows_fetched[k], wait, peer=True))
                    except SolverFailure as e2:
                        self.log.warning("could not read %r's rows from its peer: %s", self.endpoints[k].name, e2)
        report = {}
        for k, ep in enumerate(self.endpoints):
            state = "failed" if err.solver == ep.name else ("lost" if gone[k] else "stopped")
            report[ep.name] = {"committed_step": self.rows_fetched[k] - 1, "status": state}
        return report

    def _guard(self):
        """The StepClock guard: each solver's last committed row finite, its energy within the bound."""
        first = [self.history_of(k) if self._resume is not None else None for k in (0, 1)]
        case = self.case0

        def rows() -> list:
            self.drain()
            out = []
            for k in (0, 1):
                h = self.histories[k][-1] if self.histories[k] else None
                if h is None or not len(h["t"]):
                    out.append(None)
                    continue
                head = [h["step"][-1], h["t"][-1], h["kinetic"][-1], h["strain"][-1]]
                out.append(np.concatenate([np.array(head, dtype=float), np.asarray(h["probes"][-1], dtype=float)]))
            return out

        state = {}

        def guard(step: int) -> None:
            if "g" not in state:  # row 0 of both solvers is there by the first report (or came with the resume)
                self.drain()
                hs = first if first[0] is not None else [self.history_of(0), self.history_of(1)]
                state["g"] = last_row_guard(case, rows, [ep.name for ep in self.endpoints], initial_energy(hs))
            state["g"](step)

        return guard

    def fetch_one(self, k: int, timeout_s: float) -> None:
        self.add_history(k, self.endpoints[k].probe_history(self.rows_fetched[k], timeout_s))

    # -- the run -----------------------------------------------------------------------------------
    def run(self, quiet: bool = True, control: RunControl | None = None, out=None):
        """Integrate to t_end and return the :class:`~pdfe.coupling_manager.results.Result` (arrays
        and metrics in memory; ``status`` 'failed' with what both solvers committed if one fails)."""
        from pdfe.coupling_manager.metrics import result_from

        t0 = time.perf_counter()
        with LogCapture() as cap:
            outcome = self.loop(quiet, control, out)
        return result_from(self.case, "schwarz", outcome, cap.text, time.perf_counter() - t0)

    def loop(self, quiet: bool = True, control: RunControl | None = None, out=None) -> RunOutcome:
        """Integrate to t_end; a failure or a stop request ends the run with what both solvers committed kept.

        With ``out`` and solvers offering capability ``state``, ``control`` makes it write restart files there.
        """
        case, f = self.case0, self.ifc
        self.log.info(
            "Schwarz: FE %s (%d nodes, in %s, out %s), PD %s (%d nodes, in %s, out %s), mode %s, variant %s",
            self.fe_info.name,
            self.fe_info.n_nodes,
            f.fe_in,
            f.fe_out,
            self.pd_info.name,
            self.pd_info.n_nodes,
            f.pd_in,
            f.pd_out,
            self.mode,
            "jacobi (exact)" if self.mode == "peer" else case.schwarz.variant,
        )
        rec = Recorder(case, self.endpoints, [self.fe_info, self.pd_info])
        adaptive = getattr(case.schwarz, "adaptive", False)  # a plate's option (the bars have none)
        if rec.cracks is not None and not adaptive:  # a fracture run: damage near the junction stops it
            rec.cracks.zone = f.zone  # (an adaptive run: the Adapter checks both interfaces at each check)
        if adaptive and self.adapter is None:
            from pdfe.coupling_manager.adaptive import Adapter

            self.adapter = Adapter(self, rec)
        elif adaptive:  # resumed: made (and its moves replayed) by resume_from
            self.adapter.rec = rec
        if self._resume is not None:
            cp = self._resume
            rec.restore(cp.snaps, cp.snap_actual, cp.step, cp.recorder, self._infos_at)
        if control is not None and out is not None and all("state" in ep.capabilities for ep in self.endpoints):
            control.writer = self._write_checkpoint(out, rec)
        bar = Progress(case.n_steps, f"{case.name}/schwarz", quiet)
        clock = StepClock(rec, case.n_steps, bar, control, first=self.committed, guard=self._guard())
        status, error, stats, signum, solvers = "ok", None, {}, None, None
        t0 = time.perf_counter()
        try:
            if self._resume is None:
                self.fetch_history()  # row 0, the initial state; later rows come with the replies
            stats = {"peer": self._direct, "window": self._windows, "relay": self._relay}[self.mode](clock) or {}
        except RunInterrupted as err:
            status, error, signum = "interrupted", str(err), err.signum
        except RunUnstable:
            status = "unstable"  # the first unstable row is found below
        except DamageAtInterface as err:  # both solvers are alive and committed the sample's step: keep every row
            self.log.error("%s", err)
            status, error = "damage_at_interface", str(err)
            self.fetch_history()
        except SolverFailure as err:
            self.log.error("%s", err)
            solvers = self._settle(err)
            mine = solvers.get(err.solver)
            if mine is not None:  # the step it did not commit (a chunk's or a piggy-backed commit's, not the request's)
                err = err.at_step(max(mine["committed_step"], min(s["committed_step"] for s in solvers.values())) + 1)
            status, error = "unstable" if err.code == "unstable" else "failed", str(err)
            self.failed = err
            solvers.setdefault(err.solver, {})["error"] = err.reason
        finally:
            bar.close()
        loop_seconds = time.perf_counter() - t0
        merged = self.merged_histories()
        unstable = first_unstable_row(merged, case) if status in ("ok", "failed", "unstable") else None
        if unstable is not None:  # every committed step before it kept, nothing after
            status, error, solvers = "unstable", str(unstable), None
            self.log.error("%s", unstable)
            merged = keep_before(merged, unstable.row)
            rec.forget_from(unstable.row)
            for k in (0, 1):
                self.rows_fetched[k] = min(self.rows_fetched[k], unstable.row)
        last = int(merged[1]["step"][-1]) if len(merged[1]["t"]) else 0
        iters = np.array([r[1] for r in self.rows]) if self.rows else np.zeros(1)
        if solvers is None:
            solvers = {
                ep.name: {"committed_step": self.rows_fetched[k] - 1, "status": "ok" if status == "ok" else status}
                for k, ep in enumerate(self.endpoints)
            }
        extra = {
            "loop_seconds": loop_seconds,
            "transport": self.fe.transport,
            "schwarz_mode": self.mode,
            "peer_link": self.link,
            "relay_link": self.relay_link,
            "schwarz_variant": "jacobi (exact, one exchange per step)" if self.mode == "peer" else case.schwarz.variant,
            "gamma1_layers": len(self.pd_info.layers[f.pd_in].nodes),
            "gamma2_layers": len(self.fe_info.layers[f.fe_in].nodes),
            "iterations_mean": float(iters.mean()),
            "iterations_max": int(iters.max()),
            "last_committed_step": last,
            "solvers": solvers,
            **stats,
        }
        if rec.cracks is not None:  # a fracture run: the crack's metrics from the damage samples
            extra.update(rec.cracks.metrics())
        arrays = rec.collect(merged)
        if self.adapter is not None:
            more, adapt_arrays = self.adapter.finish(self.committed)
            extra.update(more)
            arrays.update(adapt_arrays)
        return RunOutcome(arrays, status, error, extra, {"iterations.log": self.iteration_log()}, self.ifc.zone, signum)

    def iteration_log(self) -> str:
        """preCICE-like per-step iteration log (one row per time step; per chunk in peer mode)."""
        lines = [
            f"# Schwarz iterations, mode {self.mode}; residual = max |change of Gamma data| "
            f"({self.case.schwarz.convergence})"
        ]
        if self.mode == "peer":
            lines.append(
                "# explicit solvers: one exchange per step is the fixed point; rows are chunks ending at TimeStep"
            )
        lines.append(f"{'TimeStep':>10} {'Iterations':>10} {'Residual':>14} {'Omega':>8}")
        lines += [f"{n:>10d} {k:>10d} {r:>14.6e} {w:>8.4f}" for n, k, r, w in self.rows]
        return "\n".join(lines) + "\n"
