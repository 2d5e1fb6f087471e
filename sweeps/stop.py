"""A sweep worker asked to stop (its SIGINT, sweeps/driver.py) stops its trial at the next lap boundary
(`check_stop`, called by sweeps/objective.py after each lap and before each run and evaluation), never in the middle
of a write to the study's storage or to MLflow: a KeyboardInterrupt raised inside the journal's lock release broke
its lock file. Kept free of imports, so that a worker sets its handler before it imports anything heavy."""

from __future__ import annotations

import threading

#: Set by a sweep worker's SIGINT handler.
STOP = threading.Event()


def check_stop():
    """A KeyboardInterrupt if the worker was asked to stop (`STOP`)."""
    if STOP.is_set():
        raise KeyboardInterrupt
