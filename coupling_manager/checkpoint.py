"""Restart files: everything a run needs to continue from a committed step, bit for bit.

``checkpoint.npz`` in the result directory holds, at one step both solvers committed:

* ``meta``: JSON (method, Schwarz mode, step, the case digest, format version);
* per solver ``k`` (``0`` FE / the monolithic solver, ``1`` PD): its exported state
  (``s<k>/state/<name>``, the arrays of the protocol's ``state_get``) and its history rows so far
  (``s<k>/history/<field>``);
* the snapshots taken so far (``snap/<step>/<k>/<field>``, with ``snap_actual``);
* the manager's own iteration state (``manager/<name>``, e.g. the relay's last Gamma data) and
  the iteration-log rows (``iterations``);
* what the recorder keeps beyond the snapshots (``recorder/<name>``: a fracture run's damage samples).
* an adaptive run (``schwarz.adaptive``): its moves so far (meta ``adaptive``, ``x_interface_right``,
  ``adaptations``; ``manager/adapt/...``), replayed on resume (:mod:`~pdfe.coupling_manager.adaptive_restart`).

Nothing is pickled (``np.load(..., allow_pickle=False)``); the file is written under a temporary
name and renamed, so a run stopped while writing keeps the previous checkpoint.
"""

from __future__ import annotations

import json
import math
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pdfe.cases.budget import available_bytes
from pdfe.protocols.messages import MAX_INDEX

FILE = "checkpoint.npz"
VERSION = 1


@dataclass
class Checkpoint:
    """The content of a restart file (see the module docstring)."""

    meta: dict
    states: list[dict[str, np.ndarray]]
    histories: list[dict[str, np.ndarray]]
    snaps: dict[int, list[dict[str, np.ndarray]]] = field(default_factory=dict)
    snap_actual: dict[int, int] = field(default_factory=dict)
    manager: dict[str, np.ndarray] = field(default_factory=dict)
    iterations: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    recorder: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def step(self) -> int:
        """The committed step the run continues from."""
        return int(self.meta["step"])


def save(out: Path, cp: Checkpoint) -> Path:
    """Write ``cp`` to ``out / checkpoint.npz`` atomically."""
    arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps({**cp.meta, "version": VERSION}))}
    for k, (state, hist) in enumerate(zip(cp.states, cp.histories)):
        arrays.update({f"s{k}/state/{n}": np.asarray(v) for n, v in state.items()})
        arrays.update({f"s{k}/history/{n}": np.asarray(v) for n, v in hist.items()})
    for step, per in cp.snaps.items():
        for k, fields in enumerate(per):
            arrays.update({f"snap/{step}/{k}/{n}": np.asarray(v) for n, v in fields.items()})
    arrays["snap_actual"] = np.array(sorted(cp.snap_actual.items()), dtype=np.int64).reshape(-1, 2)
    arrays.update({f"manager/{n}": np.asarray(v) for n, v in cp.manager.items()})
    arrays["iterations"] = np.asarray(cp.iterations, dtype=float).reshape(-1, 4)
    arrays.update({f"recorder/{n}": np.asarray(v) for n, v in cp.recorder.items()})
    path = Path(out) / FILE
    tmp = path.with_name(f".{FILE}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    os.replace(tmp, path)
    return path


#: most solvers a restart file holds (the monolithic solver, or FE and PD)
MAX_SOLVERS = 2
#: longest member name, and the largest meta member (bytes)
MAX_MEMBER_NAME = 256
MAX_META_BYTES = 1 << 20
#: the history fields every solver's rows have
HISTORY_FIELDS = ("step", "t", "probes", "kinetic", "strain")
_MEMBER = re.compile(
    r"\A(?:meta|snap_actual|iterations|s(?P<k>[0-9])/(?:state|history)/[A-Za-z0-9_.-]{1,64}"
    r"|snap/(?P<step>[0-9]{1,16})/(?P<sk>[0-9])/[A-Za-z0-9_.-]{1,64}|(?:manager|recorder)/[A-Za-z0-9_./-]{1,128})\Z"
)


def _bad(directory: Path, what: str) -> ValueError:
    return ValueError(f"--resume {str(directory)!r}: {FILE} {what}: it was not written by this pdfe, or is damaged")


def _members(directory: Path, path: Path) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Every member's name, dtype and shape, from the zip directory and the npy headers alone (nothing is
    allocated from what the file claims): stored members only (np.savez, no zip bomb), names of the restart
    format, plain numeric dtypes (the meta a string), and each header's size that of its member's bytes."""
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as err:
        raise _bad(directory, f"is not an npz file ({err})") from None
    out: dict[str, tuple[np.dtype, tuple[int, ...]]] = {}
    with zf:
        infos = zf.infolist()
        if len(infos) > 1_000_000:
            raise _bad(directory, f"has {len(infos)} members")
        disk = path.stat().st_size
        if sum(i.file_size for i in infos) > disk:
            raise _bad(directory, "claims more bytes than it holds (a compressed archive)")
        for info in infos:
            name = info.filename[:-4] if info.filename.endswith(".npy") else None
            if name is None or len(name) > MAX_MEMBER_NAME or not _MEMBER.match(name) or name in out:
                raise _bad(directory, f"has a member {info.filename[:80]!r} that is no part of a restart file")
            if info.compress_type != zipfile.ZIP_STORED or info.compress_size != info.file_size:
                raise _bad(directory, f"member {name!r} is compressed (pdfe writes them stored)")
            try:
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    fmt = np.lib.format
                    read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
                    shape, _, dtype = read(fh, max_header_size=10000)
                    header = fh.tell()
            except (ValueError, OSError, zipfile.BadZipFile, EOFError, SyntaxError) as err:
                raise _bad(directory, f"member {name!r} has no valid npy header ({err})") from None
            if (
                dtype.hasobject
                or dtype.kind not in ("f", "i", "u", "b", "U")
                or (dtype.kind == "U") != (name == "meta")
            ):
                raise _bad(directory, f"member {name!r} has dtype {dtype}")
            if len(shape) > 4 or any(type(n) is not int or n < 0 for n in shape):
                raise _bad(directory, f"member {name!r} has shape {list(shape)}")
            if header + math.prod(shape) * dtype.itemsize != info.file_size:
                raise _bad(directory, f"member {name!r} claims shape {list(shape)} of {dtype}, not what its bytes hold")
            if name == "meta" and info.file_size > MAX_META_BYTES:
                raise _bad(directory, f"has a meta member of {info.file_size} bytes")
            out[name] = (dtype, tuple(shape))
    return out


def _meta(directory: Path, text: str) -> dict:
    try:
        meta = json.loads(text)
    except ValueError as err:
        raise _bad(directory, f"has meta that is not JSON ({err})") from None
    if not isinstance(meta, dict):
        raise _bad(directory, f"has meta that is a {type(meta).__name__}, not a map")
    if meta.get("version") != VERSION:
        raise ValueError(
            f"--resume {str(directory)!r}: {FILE} has format version {str(meta.get('version'))[:40]}, "
            f"this pdfe reads {VERSION}"
        )
    n, step = meta.get("solvers"), meta.get("step")
    if type(n) is not int or not 1 <= n <= MAX_SOLVERS:
        raise _bad(directory, f"says solvers = {str(n)[:40]}, not 1..{MAX_SOLVERS}")
    if type(step) is not int or not 0 <= step <= MAX_INDEX:
        raise _bad(directory, f"says step = {str(step)[:40]}, not a whole number in 0..{MAX_INDEX}")
    for key in ("method", "mode", "case_digest"):
        if not isinstance(meta.get(key), str) or len(meta[key]) > MAX_MEMBER_NAME:
            raise _bad(directory, f"has no string {key!r} in its meta")
    return meta


def check_resumable(directory: Path) -> None:
    """Refuse (ValueError) to continue a run that stopped with status ``damage_at_interface``: its crack has reached
    the coupling zone, whose FE side cannot break, so a resumed run would stop again at its first damage sample;
    moving the zone changes the case, i.e. a new run."""
    path = Path(directory) / "metrics.json"
    try:
        metrics = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        return
    if metrics.get("status") == "damage_at_interface":
        raise ValueError(
            f"--resume {str(directory)!r}: the run stopped with status damage_at_interface ({metrics.get('error')}); "
            "it is not continued (the crack has reached the coupling zone and would stop it again at once): start a "
            "new run with coupling.x_interface farther from the crack's path"
        )


def load(directory: Path) -> Checkpoint:
    """Read the restart file of a result directory; ValueError naming what is missing or malformed, or when the run
    is not to be continued (:func:`check_resumable`).

    Everything is checked before an array is read (:func:`_members`): the metadata, the member names, each
    member's header against its size, the total against the memory free; then the histories' lengths
    and steps (rows 0, 1, ... of every field) and the snapshots' solver indices.
    """
    check_resumable(directory)
    path = Path(directory) / FILE
    if not path.is_file():
        raise ValueError(
            f"--resume {str(directory)!r}: no {FILE} there (the run wrote none: "
            "it ended before its first checkpoint, or was not given --out)"
        )
    members = _members(Path(directory), path)
    if "meta" not in members or members["meta"][1] != ():
        raise _bad(directory, "has no meta")
    total = path.stat().st_size
    room = available_bytes()
    if total > room // 2:
        raise ValueError(
            f"--resume {str(directory)!r}: {FILE} holds {total / 2**30:.2f} GiB, more than half the "
            f"{room / 2**30:.2f} GiB of memory free"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = _meta(Path(directory), str(z["meta"]))
            data = {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
        if str(err).startswith("--resume"):
            raise
        raise ValueError(f"--resume {str(directory)!r}: {FILE} cannot be read: {err}") from None
    n = meta["solvers"]
    for key in data:
        mt = _MEMBER.match(key)
        k = mt.group("k") or mt.group("sk")
        if k is not None and int(k) >= n:
            raise _bad(directory, f"has member {key!r} of solver {k}, but says solvers = {n}")
    states = [_group(data, f"s{k}/state/") for k in range(n)]
    histories = [_group(data, f"s{k}/history/") for k in range(n)]
    for k, h in enumerate(histories):
        _check_history(Path(directory), k, h)
        h["step"] = h["step"].astype(np.int64)
    snaps: dict[int, list[dict[str, np.ndarray]]] = {}
    for key, v in data.items():
        if key.startswith("snap/"):
            _, step, k, name = key.split("/", 3)
            snaps.setdefault(int(step), [{} for _ in range(n)])[int(k)][name] = v
    actual_rows = data.get("snap_actual", np.zeros((0, 2), dtype=np.int64))
    iterations = data.get("iterations", np.zeros((0, 4)))
    if (
        actual_rows.ndim != 2
        or actual_rows.shape[1] != 2
        or actual_rows.dtype.kind not in "iu"
        or iterations.ndim != 2
        or iterations.shape[1] != 4
    ):
        raise _bad(
            directory,
            f"has snap_actual of {actual_rows.dtype} {list(actual_rows.shape)} (int [n, 2]) / iterations "
            f"{list(iterations.shape)} ([n, 4])",
        )
    actual = {int(a): int(b) for a, b in actual_rows}
    return Checkpoint(
        meta,
        states,
        histories,
        snaps,
        actual,
        _group(data, "manager/"),
        iterations,
        _group(data, "recorder/"),
    )


def _check_history(directory: Path, k: int, h: dict[str, np.ndarray]) -> None:
    """Solver ``k``'s rows: every field, one row each for steps 0, 1, 2, ... (probes [rows, p])."""
    missing = [f for f in HISTORY_FIELDS if f not in h]
    if missing:
        raise _bad(directory, f"has no history {missing} of solver {k}")
    rows = h["step"].shape[0] if h["step"].ndim == 1 else -1
    if (
        rows < 1
        or h["probes"].ndim != 2
        or any(h[f].shape[:1] != (rows,) or h[f].ndim != (2 if f == "probes" else 1) for f in HISTORY_FIELDS)
    ):
        shapes = {f: list(h[f].shape) for f in HISTORY_FIELDS}
        raise _bad(directory, f"has history fields of solver {k} of inconsistent lengths {shapes}")
    if not np.array_equal(h["step"], np.arange(rows)):
        raise _bad(directory, f"has history rows of solver {k} that are not the steps 0..{rows - 1} in order")


def check_fits(directory: Path, cp: Checkpoint, n_steps: int, own_steps: list[int], snap_steps: list[int]) -> None:
    """Refuse (ValueError) a restart file that does not fit the case it is resumed with: its step beyond the
    case's ``n_steps``, solver ``k``'s history not exactly its rows 0..``own_steps[k]`` (a history cut short
    would resume to 'ok' with steps missing), a snapshot not at one of ``snap_steps`` up to the step, or
    its actual step (``snap_actual``) outside 0..step."""
    directory = Path(directory)
    if cp.step > n_steps:
        raise _bad(directory, f"says step = {cp.step}, but the case has {n_steps} steps")
    if len(own_steps) != len(cp.histories):
        raise _bad(directory, f"holds {len(cp.histories)} solvers, this method runs {len(own_steps)}")
    for k, (h, own) in enumerate(zip(cp.histories, own_steps)):
        if h["step"].shape[0] != own + 1:
            raise _bad(
                directory, f"has {h['step'].shape[0]} history rows of solver {k}, its step {own} needs {own + 1}"
            )
    due = set(snap_steps)
    for s in cp.snaps:
        if s not in due or s > cp.step:
            raise _bad(directory, f"has a snapshot of step {s}, not one of the case's snapshot steps up to {cp.step}")
        if any(not fields for fields in cp.snaps[s]):
            raise _bad(directory, f"has a snapshot of step {s} missing a solver's fields")
    for s, actual in cp.snap_actual.items():
        if s not in cp.snaps or not 0 <= actual <= cp.step:
            raise _bad(directory, f"has snap_actual [{s}, {actual}]: no such snapshot, or its step not in 0..{cp.step}")


def _group(data: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix) :]: v for k, v in data.items() if k.startswith(prefix)}
