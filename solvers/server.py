"""Serve any :class:`protocols.Solver` over ZeroMQ (ROUTER socket, msgpack + raw float64 frames).

Requests are handled one at a time. Every request is validated against its pydantic model; a
malformed frame or schema violation gets an :class:`~protocols.messages.ErrorReply` and the
server keeps serving. Mutating requests (advance, commit, rollback, run) are cached by
(op, step, iter): a repeated request after a lost reply is answered from the cache and never
executed twice.

Optional capability ``peer-explicit``: the solver exchanges its interface layers directly with
a peer solver over a PAIR socket, once per time step (see ``docs/protocol.md``).
"""

from __future__ import annotations

import logging
import os
import signal
import time

import msgpack
import numpy as np
import zmq

from protocols import messages as m
from protocols.solver_api import PROTOCOL_VERSION, CallOrderError, Solver
from protocols.wire import F64, FrameError, decode_header, encode, map_interface, validate

log = logging.getLogger("pdfe.server")

MUTATING = {"advance", "commit", "rollback", "run", "checkpoint", "restore"}


class _Fail(Exception):
    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


class PeerLink:
    """The direct FE<->PD data path of one solver: send own layer, receive and map the peer's."""

    def __init__(self, ctx: zmq.Context):
        self.sock = ctx.socket(zmq.PAIR)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.send_layer: str | None = None
        self.recv_layer: str | None = None
        self.weights: np.ndarray | None = None
        self.timeout_ms = 5000
        self._buf = np.empty(1)  # [step, values...], sized by peer_setup
        self.wait = 0.0  # seconds spent blocked in receive (exposed latency)

    def begin(self, step: int, own: np.ndarray) -> None:
        """Send this step's output-layer values: one frame, [step, values...] as float64."""
        buf = self._buf
        buf[0] = step
        buf[1:] = own
        self.sock.send(buf, copy=True)

    def end(self, step: int) -> np.ndarray:
        """Receive the peer's values for ``step`` and map them onto the input layer (weights @ values)."""
        t0 = time.perf_counter()
        try:
            msg = self.sock.recv(copy=True)
            self.wait += time.perf_counter() - t0
        except zmq.Again:
            raise _Fail("peer_timeout", f"peer sent nothing for {self.timeout_ms / 1000:g} s at step {step}") from None
        got = np.frombuffer(msg, dtype=F64)
        if got.size != self.weights.shape[1] + 1 or got[0] != step:
            raise _Fail(
                "bad_frame",
                f"peer frame for step {got[0] if got.size else '?'} with {got.size - 1} values; "
                f"expected step {step} with {self.weights.shape[1]}",
            )
        return map_interface(self.weights, got[1:])

    def close(self) -> None:
        self.sock.close(0)


class SolverServer:
    """Serve ``solver`` on ``bind`` until a shutdown request, SIGTERM or the parent's death."""

    def __init__(self, solver: Solver, bind: str = "tcp://127.0.0.1:*", parent_pid: int | None = None):
        self.solver = solver
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.bind(bind)
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.parent_pid = parent_pid
        self.ready = False
        info = solver.describe()
        self.committed = info.step_index
        self._dt = info.dt
        self.explicit = info.explicit_interface
        self.split = all(hasattr(solver, a) for a in ("predict", "interior", "correct", "trial_values"))
        self.peer: PeerLink | None = None
        self._cache_key: tuple | None = None
        self._cache_reply: list | None = None
        self._stop = False

    # -- main loop ----------------------------------------------------------------------
    def serve_forever(self) -> None:
        """Handle requests until stopped."""
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "_stop", True))
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        try:
            while not self._stop:
                if not poller.poll(500):
                    if self.parent_pid is not None and os.getppid() != self.parent_pid:
                        log.warning("parent %d is gone: exiting", self.parent_pid)
                        break
                    continue
                frames = self.sock.recv_multipart(copy=False)
                ident, body = frames[0], frames[1:]
                reply, stop = self._handle(body)
                self.sock.send_multipart([ident.bytes, *reply], copy=False)
                if stop:
                    break
        finally:
            self.close()

    def close(self) -> None:
        if self.peer is not None:
            self.peer.close()
        self.sock.close(0)
        self.solver.close()

    def _handle(self, body: list) -> tuple[list, bool]:
        req_id = -1
        try:
            header, arrays = decode_header(body)
            req_id = header.get("id", -1) if isinstance(header.get("id", -1), int) else -1
            op = header.get("op")
            model = m.REQUESTS.get(op) if isinstance(op, str) else None
            if model is None:
                raise _Fail("unknown_op", f"unknown op {op!r}; valid ops: {', '.join(sorted(m.REQUESTS))}")
            req = validate(model, header)
            key = (req.op, req.step, req.iter)
            if req.op in MUTATING and key == self._cache_key and self._cache_reply is not None:
                # repeated request (a client that lost the reply): answer again, never execute twice
                head = msgpack.unpackb(self._cache_reply[0])
                head["id"] = req.id
                return [msgpack.packb(head, use_bin_type=True), *self._cache_reply[1:]], False
            if req.op != "hello" and not self.ready:
                raise _Fail("not_ready", f"{req.op!r} before the handshake: send 'hello' first")
            reply_frames, stop = getattr(self, f"_op_{req.op}")(req, arrays)
            if req.op in MUTATING:
                self._cache_key, self._cache_reply = key, reply_frames
            return reply_frames, stop
        except FrameError as err:
            return encode(m.ErrorReply(id=max(req_id, -1), code=err.code, message=str(err), step=self.committed)), False
        except _Fail as err:
            return encode(m.ErrorReply(id=req_id, code=err.code, message=str(err), step=self.committed)), False
        except CallOrderError as err:
            return encode(m.ErrorReply(id=req_id, code="call_order", message=str(err), step=self.committed)), False
        except Exception as err:  # noqa: BLE001 - the numerics failed; say so and keep serving
            log.exception("request failed")
            msg = f"{type(err).__name__}: {err}"
            return encode(m.ErrorReply(id=req_id, code="solver_error", message=msg, step=self.committed)), False

    # -- operations -----------------------------------------------------------------------
    def _op_hello(self, req: m.HelloRequest, arrays):
        if req.protocol_version != PROTOCOL_VERSION:
            raise _Fail(
                "version_mismatch",
                f"client speaks protocol version {req.protocol_version}, this solver speaks {PROTOCOL_VERSION}",
            )
        self.ready = True
        info = self.solver.describe()
        caps = ["advance-commit"] + (["peer-explicit"] if self.explicit else [])
        if hasattr(self.solver, "save_checkpoint"):
            caps.append("checkpoint")
        return encode(m.HelloReply(id=req.id, protocol_version=PROTOCOL_VERSION, info=info, capabilities=caps)), False

    def _expect_next(self, req) -> None:
        if req.step != self.committed + 1:
            raise _Fail("out_of_order_step", f"{req.op} for step {req.step}, but the last committed step is {self.committed}: expected step {self.committed + 1}")

    def _op_advance(self, req: m.AdvanceRequest, arrays):
        s = self.solver
        if req.commit_step is not None:  # piggy-backed commit of the previous trial
            if req.commit_step != self.committed + 1 or req.step != req.commit_step + 1:
                raise _Fail("out_of_order_step", f"advance step {req.step} with commit_step {req.commit_step}, but the last committed step is {self.committed}")
            s.commit()
            self.committed += 1
        self._expect_next(req)
        for name, vals in arrays.items():
            try:
                s.set_interface(name, vals)
            except (KeyError, ValueError) as err:
                raise _Fail("bad_layer", f"set_interface({name!r}): {err.args[0] if err.args else err}") from None
        s.step()
        out = {}
        for name in req.outputs:
            try:
                out[name] = np.array(s.get_interface(name), dtype=F64)
            except KeyError as err:
                raise _Fail("bad_layer", str(err.args[0])) from None
        return encode(m.AdvanceReply(id=req.id), out), False

    def _op_commit(self, req: m.CommitRequest, arrays):
        self._expect_next(req)
        self.solver.commit()
        self.committed += 1
        return encode(m.CommitReply(id=req.id, step=self.committed, t=self._t())), False

    def _t(self) -> float:
        return float(self.committed * self._dt)

    def _op_rollback(self, req: m.RollbackRequest, arrays):
        self.solver.rollback()
        return encode(m.CommitReply(id=req.id, step=self.committed, t=self._t())), False

    def _op_checkpoint(self, req: m.CheckpointRequest, arrays):
        if not hasattr(self.solver, "save_checkpoint"):
            raise _Fail("unsupported", "this solver keeps no checkpoints")
        self.solver.save_checkpoint()
        self._checkpoint_step = self.committed
        return encode(m.CommitReply(id=req.id, step=self.committed, t=self._t())), False

    def _op_restore(self, req: m.RestoreRequest, arrays):
        if getattr(self, "_checkpoint_step", None) is None:
            raise _Fail("call_order", "restore needs a checkpoint first")
        self.solver.restore_checkpoint()
        self.committed = self._checkpoint_step
        return encode(m.CommitReply(id=req.id, step=self.committed, t=self._t())), False

    def _op_fields(self, req, arrays):
        return encode(m.Reply(id=req.id), self.solver.fields()), False

    def _op_energies(self, req, arrays):
        return encode(m.EnergiesReply(id=req.id, energies=self.solver.energies())), False

    def _op_history(self, req: m.HistoryRequest, arrays):
        h = self.solver.probe_history(req.first_row)
        return encode(m.Reply(id=req.id), {k: np.asarray(v, dtype=F64) for k, v in h.items()}), False

    def _op_shutdown(self, req, arrays):
        return encode(m.Reply(id=req.id)), True

    # -- optional peer-to-peer data path -----------------------------------------------------
    def _need_peer(self) -> PeerLink:
        if not self.explicit:
            raise _Fail("unsupported", "peer-explicit needs output layers independent of input layers (explicit solver)")
        if self.peer is None:
            self.peer = PeerLink(self.ctx)
        return self.peer

    def _op_peer_bind(self, req: m.PeerBindRequest, arrays):
        p = self._need_peer()
        p.sock.bind(req.endpoint)
        return encode(m.PeerBindReply(id=req.id, endpoint=p.sock.getsockopt_string(zmq.LAST_ENDPOINT))), False

    def _op_peer_connect(self, req: m.PeerConnectRequest, arrays):
        p = self._need_peer()
        p.sock.connect(req.endpoint)
        return encode(m.Reply(id=req.id)), False

    def _op_peer_setup(self, req: m.PeerSetupRequest, arrays):
        p = self._need_peer()
        info = self.solver.describe()
        for name, role in ((req.send_layer, "output"), (req.recv_layer, "input")):
            if name not in info.layers or info.layers[name].role != role:
                raise _Fail("bad_layer", f"{name!r} is not an {role} layer; layers: {sorted(info.layers)}")
        w = arrays.get("weights")
        n_in = len(info.layers[req.recv_layer].nodes)
        if w is None or w.ndim != 2 or w.shape[0] != n_in:
            raise _Fail("schema", f"peer_setup needs arrays.weights of shape [{n_in}, n_peer_out], got {None if w is None else list(w.shape)}")
        p.send_layer, p.recv_layer, p.weights = req.send_layer, req.recv_layer, np.array(w)
        p._buf = np.empty(1 + len(info.layers[req.send_layer].nodes))
        p.timeout_ms = int(req.peer_timeout_s * 1000)
        p.sock.setsockopt(zmq.RCVTIMEO, p.timeout_ms)
        return encode(m.Reply(id=req.id)), False

    def _op_run(self, req: m.RunRequest, arrays):
        p = self.peer
        if p is None or p.weights is None:
            raise _Fail("call_order", "run needs peer_bind/peer_connect and peer_setup first")
        self._expect_next(req)
        t0 = time.perf_counter()
        p.wait = 0.0
        try:
            peer_steps(self.solver, self.split, p, req.step, req.n_steps)
        finally:
            self.committed = self._committed_index()
        seconds = time.perf_counter() - t0
        return encode(m.RunReply(id=req.id, step=self.committed, t=self._t(), seconds=seconds, wait_seconds=p.wait)), False

    def _committed_index(self) -> int:
        idx = getattr(self.solver, "step_index", None)
        return int(idx) if idx is not None else self.solver.describe().step_index


def peer_steps(solver: Solver, split: bool, link: PeerLink, first: int, n: int) -> None:
    """The per-step loop of the direct data path: for each step, the output layer's trial
    values go to the peer, the input layer is set from the peer's values (mapped by the
    weights), the step is completed and committed.

    With the split phases of LinearExplicitSolver, the bulk force K_A u is computed while the
    peer's frame is in flight, and the next step's output values (``early_output``, bitwise
    those of the next predict) leave as soon as the peer's data is in, before the bulk of the
    step is finished. Other solvers step twice (the first with stale inputs, exact for explicit
    output layers). The arithmetic equals the in-process loop of :mod:`coupling_manager.schwarz`.
    """
    if not split:
        for step in range(first, first + n):
            solver.step()
            link.begin(step, solver.get_interface(link.send_layer))
            solver.set_interface(link.recv_layer, link.end(step))
            solver.step()
            solver.commit()
        return
    early = hasattr(solver, "early_output")
    last = first + n - 1
    solver.predict()
    link.begin(first, solver.trial_values(link.send_layer))
    for step in range(first, last + 1):
        solver.interior()
        solver.set_interface(link.recv_layer, link.end(step))
        if early and step < last:
            nxt = solver.early_output(link.send_layer)
            link.begin(step + 1, nxt)
        solver.correct()
        solver.commit()
        if step < last:
            solver.predict()
            if not early:
                link.begin(step + 1, solver.trial_values(link.send_layer))
            elif step % 256 == 0 and not np.array_equal(nxt, solver.trial_values(link.send_layer)):
                # sampled self-check (tests compare every step against the in-process run)
                raise RuntimeError(f"early output of step {step + 1} differs from its predict(): the split step is inconsistent")
