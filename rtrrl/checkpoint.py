"""Model checkpoints: the architecture (`rtrrl.model.ModelSpec`) and the weights, in one file.

File layout: 8-byte little-endian header length, a UTF-8 JSON header {"format", "spec", "meta"}, then
`equinox.tree_serialise_leaves` bytes. Loading rebuilds the model skeleton from the stored spec, so a
checkpoint needs no code-side configuration; `expect=` turns an architecture mismatch into a clear
error. Writes are atomic (temporary file + rename) and refuse non-finite weights.
"""

from __future__ import annotations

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
    header = json.dumps({"format": FORMAT, "spec": spec.to_json(), "meta": meta or {}}).encode()
    body = io.BytesIO()
    eqx.tree_serialise_leaves(body, model)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(struct.pack("<Q", len(header)) + header + body.getvalue())
    tmp.replace(path)
    return path


def read_header(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint not found")
    raw = path.read_bytes()
    try:
        (n,) = struct.unpack("<Q", raw[:8])
        header = json.loads(raw[8 : 8 + n].decode())
    except Exception as err:
        raise CheckpointError(f"{path}: not an rtrrl checkpoint ({err})") from err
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
    return header


def _weights_bytes(path: Path) -> bytes:
    """The serialised leaves: what follows the header."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    return raw[8 + n :]


def weights_digest(path: Path) -> str:
    """The first 16 hex digits of the SHA-256 of a checkpoint's weights (its header left out), so that two
    files with the same weights match whatever their metadata say."""
    import hashlib

    read_header(path)
    return hashlib.sha256(_weights_bytes(path)).hexdigest()[:16]


def load_model(path: Path, expect: dict | None = None) -> tuple[ModelSpec, BCModel, dict]:
    """(spec, model, meta). `expect` maps spec fields to required values (e.g. {"cell": "lru"})."""
    path = Path(path)
    header = read_header(path)
    spec = ModelSpec.from_json(header["spec"])
    for name, value in (expect or {}).items():
        stored = getattr(spec, name)
        if (tuple(stored) if isinstance(stored, (list, tuple)) else stored) != (
            tuple(value) if isinstance(value, (list, tuple)) else value
        ):
            raise CheckpointError(f"{path}: written for {name}={stored!r}, but {name}={value!r} was expected")
    skeleton = spec.build(jax.random.PRNGKey(0))
    try:
        model = eqx.tree_deserialise_leaves(io.BytesIO(_weights_bytes(path)), skeleton)
    except Exception as err:
        raise CheckpointError(f"{path}: weights do not match the stored architecture {spec} ({err})") from err
    return spec, model, header["meta"]

