"""Recurrent cells with online gradients. See `rtrrl.cells.base` for the shared interface."""

from __future__ import annotations

import jax

from rtrrl.cells.base import OnlineCell
from rtrrl.cells.ctrnn import CTRNN
from rtrrl.cells.lrcssm import LrcSSM
from rtrrl.cells.lru import LRU

#: Cell types by the name used in params.yaml and on the command line.
CELLS: dict[str, type[OnlineCell]] = {"ctrnn": CTRNN, "lru": LRU, "lrcssm": LrcSSM}


def make_cell(kind: str, input_size: int, hidden_size: int, *, key: jax.Array, **options) -> OnlineCell:
    """Build a cell by name; `options` go to its constructor (e.g. ``rule="rtrl"`` for the CT-RNN)."""
    try:
        cls = CELLS[kind]
    except KeyError:
        raise ValueError(f"unknown cell type {kind!r}; choose one of {sorted(CELLS)}") from None
    return cls(input_size, hidden_size, key=key, **options)


__all__ = ["CELLS", "CTRNN", "LRU", "LrcSSM", "OnlineCell", "make_cell"]
