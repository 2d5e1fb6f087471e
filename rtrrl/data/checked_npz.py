"""Reading `.npz` files against a schema of field dtypes and shapes; errors name the file and the field.

Every error is one line, `<file>: field '<name>' <what is wrong>, expected <what>`: an unreadable archive,
a member that cannot be read (e.g. a bad CRC-32), a missing field, a wrong dtype or shape, and non-finite
values (NaN, ±inf) in a float field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class DemoFormatError(ValueError):
    """A demonstration file that does not follow the documented format."""


def _reason(err: Exception) -> str:
    """The exception's message on one line."""
    return " ".join(str(err).split()) or type(err).__name__


def _matches(shape: tuple, want: tuple) -> bool:
    return len(shape) == len(want) and all(w is None or w == v for w, v in zip(want, shape))


def _dtype_names(dtypes: tuple) -> str:
    abstract = (np.integer, np.floating, np.number)
    return " or ".join(d.__name__ if d in abstract else np.dtype(d).name for d in dtypes)


def _shape_names(shapes: tuple) -> str:
    """'(T, 3) or (3,)': shapes as Python writes them, `None` as T."""
    return " or ".join("(" + ", ".join("T" if s is None else str(s) for s in w) + ("," if len(w) == 1 else "") + ")"
                       for w in shapes)


def check_finite(path: Path, name: str, value: np.ndarray) -> None:
    """Raise naming the first non-finite entry of a float array (integers are always finite)."""
    if not np.issubdtype(value.dtype, np.floating):
        return
    bad = ~np.isfinite(value)
    if bad.any():
        index = tuple(int(i) for i in np.unravel_index(np.argmax(bad), value.shape))
        raise DemoFormatError(f"{path}: field '{name}' has {int(bad.sum())} non-finite value(s), the first "
                              f"({value[index]}) at index {index}; expected finite numbers")


def _read(path: Path, data, name: str) -> np.ndarray:
    try:
        return data[name]
    except Exception as err:  # a corrupt member: bad CRC-32, truncated stream, not an array
        raise DemoFormatError(f"{path}: field '{name}' cannot be read ({_reason(err)})") from err


def load_checked(path: Path, schema: dict) -> dict:
    """{field: array} for every field of `schema` = {name: (dtype or tuple of dtypes, shape or tuple of shapes)};
    `None` in a shape matches any length. Float fields must be finite."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as err:
        raise DemoFormatError(f"{path}: not a readable .npz file ({_reason(err)})") from err
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise DemoFormatError(f"{path}: not an .npz archive (a single {type(data).__name__})")
    fields = {}
    with data:
        for name, (dtype, shapes) in schema.items():
            if name not in data.files:
                raise DemoFormatError(f"{path}: field '{name}' is missing")
            value = _read(path, data, name)
            dtypes = dtype if isinstance(dtype, tuple) else (dtype,)
            if not any(np.issubdtype(value.dtype, d) for d in dtypes):
                raise DemoFormatError(f"{path}: field '{name}' has dtype {value.dtype}, "
                                      f"expected {_dtype_names(dtypes)}")
            shapes = shapes if shapes and isinstance(shapes[0], tuple) else (shapes,)
            if not any(_matches(value.shape, want) for want in shapes):
                raise DemoFormatError(f"{path}: field '{name}' has shape {value.shape}, "
                                      f"expected {_shape_names(shapes)}")
            check_finite(path, name, value)
            fields[name] = value
    return fields
