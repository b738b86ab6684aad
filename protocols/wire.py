"""Framing: pydantic message + numpy arrays <-> ZeroMQ multipart frames (msgpack + raw float64).

Frame 0: msgpack map of the message (its ``arrays`` field maps each array name to its shape).
Frames 1..n: the arrays' bytes, little-endian float64, C order, in the order of ``arrays``.
On receive the arrays are views onto the frames' buffers (zero-copy).
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

F64 = np.dtype("<f8")


class FrameError(ValueError):
    """A multipart message that cannot be decoded; ``code`` says why (bad_frame or schema)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


def encode(msg: BaseModel, arrays: dict[str, np.ndarray] | None = None) -> list[bytes | memoryview]:
    """Frames of ``msg`` with ``arrays`` attached (their shapes are written into ``msg.arrays``)."""
    arrays = arrays or {}
    header = msg.model_dump(mode="json", exclude_none=True)  # optional fields left out when unset
    header["arrays"] = {k: list(np.shape(v)) for k, v in arrays.items()}
    frames: list[bytes | memoryview] = [msgpack.packb(header, use_bin_type=True)]
    for v in arrays.values():
        a = np.ascontiguousarray(v, dtype=F64)
        frames.append(memoryview(a).cast("B") if a.size else b"")
    return frames


def decode_header(frames: list) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Unpack frame 0 into a dict and the following frames into arrays (views, no copy)."""
    if not frames:
        raise FrameError("bad_frame", "empty message")
    raw = frames[0].buffer if hasattr(frames[0], "buffer") else frames[0]
    try:
        header = msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except Exception as err:  # noqa: BLE001 - any decoding failure is a bad frame
        raise FrameError("bad_frame", f"frame 0 is not msgpack: {err}") from None
    if not isinstance(header, dict):
        raise FrameError("bad_frame", f"frame 0 must be a msgpack map, got {type(header).__name__}")
    shapes = header.get("arrays", {}) or {}
    if not isinstance(shapes, dict):
        raise FrameError("schema", "'arrays' must map array names to shapes")
    if len(shapes) != len(frames) - 1:
        raise FrameError("bad_frame", f"'arrays' lists {len(shapes)} arrays but {len(frames) - 1} data frames follow")
    arrays: dict[str, np.ndarray] = {}
    for (name, shape), fr in zip(shapes.items(), frames[1:]):
        buf = fr.buffer if hasattr(fr, "buffer") else fr
        try:
            shape = tuple(int(s) for s in shape)
            a = np.frombuffer(buf, dtype=F64)
            arrays[name] = a.reshape(shape)
        except (TypeError, ValueError) as err:
            raise FrameError("bad_frame", f"array {name!r}: {len(buf)} bytes do not fit float64 shape {shape}: {err}") from None
    return header, arrays


def validate(model: type[BaseModel], header: dict[str, Any]) -> BaseModel:
    """Validate a decoded header against ``model``; schema violations raise FrameError('schema')."""
    try:
        return model.model_validate(header)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"]) or "(message)"
        raise FrameError("schema", f"{model.__name__}: field {loc}: {first['msg']} (got {first.get('input')!r})") from None


def map_interface(weights: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Input-layer values (m) from a peer's output-layer values: ``weights @ values``.

    The values are first copied into a fresh (aligned) float64 buffer, so the product is bitwise
    the same whether they came from memory (in process) or from a ZeroMQ frame.
    """
    return weights @ np.array(values, dtype=F64)
