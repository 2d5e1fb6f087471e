"""Test order: pytest-xdist hands test files to its two workers in collection order (`--dist loadfile
--no-loadscope-reorder`; by default it would sort files by their number of tests and start the one-test
smoke `dvc repro`, ≈ 7 min, last), so the longest files are collected first.

Compilation: one persistent XLA cache (`.jax_cache/tests`, at most 1 GiB, least recently used out) for every
process of the run (both workers, the sweeps' and studies' worker processes, the pipeline's stages), so a small
program compiled by one test is loaded by the next: tests/test_sweeps.py measured 412 s without it and 263 s
starting from an empty one (one core). The key is the program and the compiler, so a cached entry never stands
in for changed code. Set JAX_COMPILATION_CACHE_DIR to use another folder."""

import os
from pathlib import Path

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".jax_cache" / "tests"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(1 << 30))  # bounded, and the cache then locks its files

LONGEST_FIRST = ["test_pipeline.py", "test_agent_finetuning.py", "test_sweeps.py", "test_carracing.py",
                 "test_linetracking_pipeline.py", "test_fast_carracing.py"]


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
