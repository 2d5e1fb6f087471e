"""Model checkpoints: the architecture (`rtrrl.model.ModelSpec`) and the weights, in one file.

File layout: 8-byte little-endian header length, a UTF-8 JSON header {"format", "spec", "meta", "weights"}, then
`equinox.tree_serialise_leaves` bytes. Loading rebuilds the model skeleton from the stored spec, so a
checkpoint needs no code-side configuration; `expect=` turns an architecture mismatch into a clear
error. Writes are atomic (temporary file + rename) and refuse non-finite weights.

Every way a file can be bad is one `CheckpointError` naming the file and what is wrong with it: missing, empty,
not a checkpoint, truncated (how many bytes of how many are there), corrupt (the header's SHA-256 of the weights,
`"weights"`, does not match the bytes: a flipped bit), or written for another architecture. Files written before
the header carried the digest are checked against the size their stored architecture serialises to.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
from pathlib import Path

import equinox as eqx
import jax

from rtrrl.guard import all_finite
from rtrrl.model import BCModel, ModelSpec
from rtrrl.policy import action_scale

FORMAT = "rtrrl-model-v2"
#: v1 squashed the policy onto the environment's (asymmetric) box; v2 onto the symmetric m·tanh(u).
OLD_BOX_FORMAT = "rtrrl-model-v1"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, or written for another architecture."""


def save_model(path: Path, spec: ModelSpec, model: BCModel, meta: dict | None = None) -> Path:
    if not bool(all_finite(eqx.filter(model, eqx.is_inexact_array))):
        raise FloatingPointError(f"refusing to write non-finite weights to {path}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = io.BytesIO()
    eqx.tree_serialise_leaves(body, model)
    weights = body.getvalue()
    header = json.dumps({"format": FORMAT, "spec": spec.to_json(), "meta": meta or {},
                         "weights": {"bytes": len(weights), "sha256": hashlib.sha256(weights).hexdigest()}}).encode()
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(struct.pack("<Q", len(header)) + header + weights)
    tmp.replace(path)
    return path


def _read(path: Path) -> bytes:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"{path}: cannot be read ({err.strerror or err})") from None
    if not raw:
        raise CheckpointError(f"{path}: empty file, not a checkpoint")
    return raw


def _split(path: Path, raw: bytes) -> tuple[dict, bytes]:
    """(header, weights bytes) of a checkpoint's contents; a `CheckpointError` for anything else."""
    if len(raw) < 8:
        raise CheckpointError(f"{path}: {len(raw)} bytes, not an rtrrl checkpoint (or truncated inside its first 8)")
    (n,) = struct.unpack("<Q", raw[:8])
    text = raw[8 : 8 + n]
    try:
        header = json.loads(text.decode())
        if not isinstance(header, dict):
            raise ValueError(f"the header is a JSON {type(header).__name__}")
    except (UnicodeDecodeError, ValueError) as err:
        if 8 + n > len(raw) and raw[8:9] == b"{":
            raise CheckpointError(f"{path}: truncated: {len(raw)} bytes, its header alone needs {8 + n}") from None
        raise CheckpointError(f"{path}: not an rtrrl checkpoint ({type(err).__name__}: {err})") from None
    return header, raw[8 + n :]


def read_header(path: Path) -> dict:
    header, _ = _split(Path(path), _read(path))
    _check_format(Path(path), header)
    return header


def _check_format(path: Path, header: dict):
    if header.get("format") == OLD_BOX_FORMAT:
        spec = header.get("spec", {})
        low, high = spec.get("action_low"), spec.get("action_high")
        raise CheckpointError(
            f"{path}: written for the policy box low={low}, high={high} (a = low + (high − low)(tanh u + 1)/2); "
            f"this version acts on the symmetric box a = m·tanh(u), m = max(|low|, |high|) = "
            f"{list(action_scale(low, high)) if low and high else '?'}: pretrain the model again"
        )
    if header.get("format") != FORMAT:
        raise CheckpointError(f"{path}: unknown checkpoint format {header.get('format')!r}, expected {FORMAT!r}")


def _check_weights(path: Path, header: dict, weights: bytes):
    """Truncation and corruption of the weights, by the header's record of them (files that have one)."""
    record = header.get("weights")
    if not isinstance(record, dict):
        return
    expected = record.get("bytes")
    if isinstance(expected, int) and len(weights) != expected:
        what = "truncated" if len(weights) < expected else "longer than written"
        raise CheckpointError(f"{path}: {what}: {len(weights)} bytes of weights, {expected} were written")
    if record.get("sha256") != hashlib.sha256(weights).hexdigest():
        raise CheckpointError(f"{path}: corrupt: its weights do not match the SHA-256 written with them "
                              "(a changed byte); pretrain or copy it again")


def weights_digest(path: Path) -> str:
    """The first 16 hex digits of the SHA-256 of a checkpoint's weights (its header left out), so that two
    files with the same weights match whatever their metadata say."""
    header, weights = _split(Path(path), _read(path))
    _check_format(Path(path), header)
    return hashlib.sha256(weights).hexdigest()[:16]


def load_model(path: Path, expect: dict | None = None) -> tuple[ModelSpec, BCModel, dict]:
    """(spec, model, meta). `expect` maps spec fields to required values (e.g. {"cell": "lru"})."""
    path = Path(path)
    header, weights = _split(path, _read(path))
    _check_format(path, header)
    _check_weights(path, header, weights)
    try:
        spec = ModelSpec.from_json(header["spec"])
        skeleton = spec.build(jax.random.PRNGKey(0))
    except Exception as err:  # noqa: BLE001 — a header that names no buildable model
        raise CheckpointError(f"{path}: its header describes no model this code can build "
                              f"({type(err).__name__}: {err})") from None
    for name, value in (expect or {}).items():
        stored = getattr(spec, name)
        if (tuple(stored) if isinstance(stored, (list, tuple)) else stored) != (
            tuple(value) if isinstance(value, (list, tuple)) else value
        ):
            raise CheckpointError(f"{path}: written for {name}={stored!r}, but {name}={value!r} was expected")
    try:
        model = eqx.tree_deserialise_leaves(io.BytesIO(weights), skeleton)
    except Exception as err:  # noqa: BLE001
        expected = len(_serialised(skeleton))
        if len(weights) < expected:
            raise CheckpointError(f"{path}: truncated: {len(weights)} bytes of weights, its architecture has "
                                  f"{expected}") from None
        raise CheckpointError(f"{path}: weights do not match the stored architecture {spec} "
                              f"({type(err).__name__}: {err})") from None
    return spec, model, header.get("meta", {})


def _serialised(model) -> bytes:
    body = io.BytesIO()
    eqx.tree_serialise_leaves(body, model)
    return body.getvalue()

