"""Shared fixtures: real YADE packings (small), prepared once per test session."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def packing_cache(tmp_path_factory) -> Path:
    """Packings consolidated by this session (FEMXDEM_TEST_CACHE keeps them across runs).

    Also the cache of every `femxdem` subprocess the tests start (FEMXDEM_CACHE)."""
    keep = os.environ.get("FEMXDEM_TEST_CACHE")
    base = Path(keep) if keep else tmp_path_factory.mktemp("cache")
    os.environ["FEMXDEM_CACHE"] = str(base)
    from rve_sampling.packing import default_cache_dir
    return default_cache_dir()


@pytest.fixture(scope="session")
def dense300(packing_cache):
    from rve_sampling.packing import PackingSpec, prepare_packing
    return prepare_packing(PackingSpec(n_particles=300, void_ratio=0.528, seed=1), packing_cache)


@pytest.fixture(scope="session")
def dense100(packing_cache):
    from rve_sampling.packing import PackingSpec, prepare_packing
    return prepare_packing(PackingSpec(n_particles=100, void_ratio=0.55, seed=3), packing_cache)
