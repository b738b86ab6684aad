"""How the manager talks to a solver: in process (a Solver object) or over ZeroMQ (a client).

Both endpoints offer the same calls, so the Schwarz loop is written once:
``hello``, ``advance_send`` / ``advance_recv`` (set interface + step + get interface in one
request), ``commit``, ``rollback``, ``fields``, ``probe_history``, and, for the direct data path,
``peer_bind`` / ``peer_connect`` / ``peer_setup`` / ``run_send`` / ``run_recv``.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np
import zmq

from protocols import messages as m
from protocols.solver_api import Solver, SolverInfo
from protocols.wire import decode_header, encode, validate


class SolverFailure(RuntimeError):
    """A solver died, hung past its timeout or replied with an error; the message says which and where."""

    def __init__(self, solver: str, message: str, step: int | None = None, iteration: int | None = None):
        where = "" if step is None else f" at time step {step}" + ("" if iteration is None else f", iteration {iteration}")
        super().__init__(f"solver {solver!r}{where}: {message}")
        self.solver, self.step, self.iteration = solver, step, iteration


class InprocEndpoint:
    """A solver object in this process behind the endpoint calls."""

    transport = "inproc"

    def __init__(self, solver: Solver, name: str):
        self.solver, self.name = solver, name
        self._pending: dict[str, np.ndarray] | None = None
        self.split = all(hasattr(solver, a) for a in ("predict", "interior", "correct", "trial_values"))

    def hello(self) -> tuple[SolverInfo, list[str]]:
        info = self.solver.describe()
        caps = ["advance-commit"] + (["peer-explicit"] if info.explicit_interface else [])
        return info, caps + (["checkpoint"] if hasattr(self.solver, "save_checkpoint") else [])

    def describe(self) -> SolverInfo:
        return self.solver.describe()

    def advance_send(self, step: int, it: int, inputs: dict[str, np.ndarray], outputs: list[str], commit_step: int | None = None) -> None:
        s = self.solver
        if commit_step is not None:
            s.commit()
        for k, v in inputs.items():
            s.set_interface(k, v)
        s.step()
        self._pending = {k: np.array(s.get_interface(k)) for k in outputs}

    def advance_recv(self, step: int, it: int) -> dict[str, np.ndarray]:
        out, self._pending = self._pending, None
        return out

    def commit_send(self, step: int, it: int = 0) -> None:
        self.solver.commit()

    def commit_recv(self, step: int) -> None:
        return None

    def rollback(self, step: int) -> None:
        self.solver.rollback()

    def checkpoint(self, step: int) -> None:
        self.solver.save_checkpoint()

    def restore(self, step: int, it: int = 0) -> None:
        self.solver.restore_checkpoint()

    def fields(self) -> dict[str, np.ndarray]:
        return self.solver.fields()

    def probe_history(self, first_row: int = 0) -> dict[str, np.ndarray]:
        return self.solver.probe_history(first_row)

    def close(self) -> None:
        self.solver.close()


class ZmqEndpoint:
    """A solver process behind a DEALER socket. Every wait is bounded by a timeout and a liveness check."""

    transport = "zmq"

    def __init__(self, endpoint: str, name: str, process=None, timeout_s: float = 10.0, ctx: zmq.Context | None = None):
        self.endpoint, self.name, self.process = endpoint, name, process
        self.timeout_s = timeout_s
        self.ctx = ctx or zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(endpoint)
        self._ids = itertools.count(1)
        self._waiting: tuple[int, str, int, int] | None = None
        self.info: SolverInfo | None = None
        self.run_seconds = 0.0  # direct data path: time inside 'run' requests, and waiting for the peer
        self.wait_seconds = 0.0

    # -- transport ------------------------------------------------------------------------------
    def send(self, msg: m.Request, arrays: dict[str, np.ndarray] | None = None) -> None:
        self.sock.send_multipart(encode(msg, arrays), copy=False)
        self._waiting = (msg.id, msg.op, msg.step, msg.iter)

    def recv(self, model: type[m.Reply] = m.Reply, timeout_s: float | None = None) -> tuple[Any, dict[str, np.ndarray]]:
        """Wait for the reply to the last request; raise SolverFailure on death, timeout or error reply."""
        req_id, op, step, it = self._waiting
        timeout = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SolverFailure(self.name, f"no reply to {op!r} within {timeout:.3g} s (hung?)", step, it or None)
            if self.sock.poll(min(100, max(1, int(left * 1000)))):
                frames = self.sock.recv_multipart(copy=False)
                header, arrays = decode_header(frames)
                if header.get("id") not in (req_id, -1):
                    continue  # a late reply to an earlier, timed-out request
                if not header.get("ok", False):
                    err = m.ErrorReply.model_validate(header)
                    raise SolverFailure(self.name, f"{op!r} failed [{err.code}]: {err.message}", step, it or None)
                self._waiting = None
                return validate(model, header), arrays
            if self.process is not None and self.process.poll() is not None:
                raise SolverFailure(self.name, f"process exited with code {self.process.returncode} during {op!r}", step, it or None)

    def request(self, msg: m.Request, arrays=None, model: type[m.Reply] = m.Reply, timeout_s: float | None = None):
        self.send(msg, arrays)
        return self.recv(model, timeout_s)

    def _id(self) -> int:
        return next(self._ids)

    # -- lifecycle -------------------------------------------------------------------------------
    def hello(self, timeout_s: float = 30.0) -> tuple[SolverInfo, list[str]]:
        rep, _ = self.request(m.HelloRequest(id=self._id()), model=m.HelloReply, timeout_s=timeout_s)
        self.info = rep.info
        return rep.info, rep.capabilities

    def describe(self) -> SolverInfo:
        return self.info

    def advance_send(self, step: int, it: int, inputs: dict[str, np.ndarray], outputs: list[str], commit_step: int | None = None) -> None:
        self.send(m.AdvanceRequest(id=self._id(), step=step, iter=it, outputs=outputs, commit_step=commit_step), inputs)

    def advance_recv(self, step: int, it: int) -> dict[str, np.ndarray]:
        return self.recv(m.AdvanceReply)[1]

    def commit_send(self, step: int, it: int = 0) -> None:
        self.send(m.CommitRequest(id=self._id(), step=step, iter=it))

    def commit_recv(self, step: int) -> None:
        self.recv(m.CommitReply)

    def rollback(self, step: int) -> None:
        self.request(m.RollbackRequest(id=self._id(), step=step), model=m.CommitReply)

    def checkpoint(self, step: int) -> None:
        self.request(m.CheckpointRequest(id=self._id(), step=step), model=m.CommitReply)

    def restore(self, step: int, it: int = 0) -> None:
        self.request(m.RestoreRequest(id=self._id(), step=step, iter=it), model=m.CommitReply)

    def fields(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self.request(m.FieldsRequest(id=self._id()))[1].items()}

    def probe_history(self, first_row: int = 0) -> dict[str, np.ndarray]:
        _, arr = self.request(m.HistoryRequest(id=self._id(), first_row=first_row))
        out = {k: v.copy() for k, v in arr.items()}
        out["step"] = out["step"].astype(np.int64)
        return out

    # -- direct data path ------------------------------------------------------------------------
    def peer_bind(self, endpoint: str) -> str:
        rep, _ = self.request(m.PeerBindRequest(id=self._id(), endpoint=endpoint), model=m.PeerBindReply)
        return rep.endpoint

    def peer_connect(self, endpoint: str) -> None:
        self.request(m.PeerConnectRequest(id=self._id(), endpoint=endpoint))

    def peer_setup(self, send_layer: str, recv_layer: str, weights: np.ndarray, peer_timeout_s: float) -> None:
        self.request(
            m.PeerSetupRequest(id=self._id(), send_layer=send_layer, recv_layer=recv_layer, peer_timeout_s=peer_timeout_s),
            {"weights": weights},
        )

    def run_send(self, first_step: int, n_steps: int) -> None:
        self.send(m.RunRequest(id=self._id(), step=first_step, n_steps=n_steps))

    def run_recv(self, timeout_s: float) -> m.RunReply:
        rep = self.recv(m.RunReply, timeout_s)[0]
        self.run_seconds += rep.seconds
        self.wait_seconds += rep.wait_seconds or 0.0
        return rep

    def shutdown(self, timeout_s: float = 2.0) -> None:
        try:
            self.request(m.ShutdownRequest(id=self._id()), timeout_s=timeout_s)
        except SolverFailure:
            pass

    def close(self) -> None:
        self.sock.close(0)
