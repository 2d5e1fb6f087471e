"""Process-level settings for latency-bound JAX work on the CPU."""

from __future__ import annotations

import os
import time


def _idlest(cores: list[int], interval: float = 0.1) -> int:
    """The core among `cores` with the most idle time over `interval` seconds (from /proc/stat)."""

    def idle() -> dict[int, int]:
        out = {}
        with open("/proc/stat") as f:
            for line in f:
                name, *fields = line.split()
                if name.startswith("cpu") and name != "cpu":
                    out[int(name[3:])] = int(fields[3]) + int(fields[4])  # idle + iowait jiffies
        return out

    try:
        before = idle()
        time.sleep(interval)
        after = idle()
        return max(cores, key=lambda c: after.get(c, 0) - before.get(c, 0))
    except (OSError, ValueError, IndexError):
        return cores[0]


def pin_to_one_core(core: int | None = None) -> int | None:
    """Restrict this process to one CPU core (by default the idlest one now, so that runs started side by side
    spread over the cores); returns the core, or None where affinity is unsupported.

    It also makes the results independent of the machine's core count. XLA's CPU runtime splits a kernel's
    work over a thread pool sized by the cores the process may use (no XLA flag changes that), and the
    rounding follows the split: behaviour cloning of LrcSSM seed 1 on 2 cores and on 1 gave train losses that
    differ from epoch 0 on (1.3352857615 against 1.3352857580), and after 20 epochs clones whose mode scored
    653, 61, 767 against 637, 615, 741.

    A batch-1 RTRRL step is a chain of tiny XLA kernels. On a 2-core machine XLA's CPU runtime hands
    independent kernels to a second thread, and the hand-offs cost more than the kernels: pinned, an
    LrcSSM traced step (H = 64) measured 50 µs instead of 110 µs. Call before JAX runs its first
    computation (the CPU thread pool is sized then). Two fine-tuning runs that both pinned core 0 measured
    2.0 ms per agent step instead of 0.6 ms, hence the idlest core by default.
    """
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    chosen = _idlest(allowed) if core is None else allowed[core % len(allowed)]
    os.sched_setaffinity(0, {chosen})
    return chosen


def enable_compilation_cache(folder: os.PathLike) -> None:
    """Keep compiled XLA programs in `folder` across processes: the pipeline's stages compile the same agent
    step and BC loss again and again (a repeat start measured ≈ 4 s instead of ≈ 17 s with the cache). Where
    JAX's own variables are set (JAX_COMPILATION_CACHE_DIR, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS), they
    win: the test suite shares one cache between all its processes (tests/conftest.py)."""
    import jax

    jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", os.fspath(folder)))
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", 0.5)))


def exit_with_parent(poll_s: float = 2.0):
    """End this worker process when the process that spawned it is gone (killed by any signal). A worker that
    outlives its sweep goes on writing into the study's storage behind the user's back (measured: a grid
    worker left by `pkill -f grid.py` completed trials in the next study at the same journal path; a
    fine-tuning study's worker went on after `pkill -f finetune_study.py`)."""
    import threading

    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()
