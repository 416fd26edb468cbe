"""Shared fixtures: real YADE packings (small), prepared once per test session.

Markers (``make test-fast`` runs ``-m "not requires_yade and not requires_mpi and not requires_torch and not slow"``):
``requires_yade`` (the DEM: set on every test that uses a packing fixture or a module that
declares it), ``requires_mpi`` (mpirun), ``requires_torch``, ``slow`` (over ~30 s).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

YADE_FIXTURES = {"packing_cache", "dense300", "dense100"}


def pytest_configure(config):
    for name, what in [("requires_yade", "runs YADE (the DEM)"),
                       ("requires_mpi", "starts mpirun"),
                       ("requires_torch", "imports torch"),
                       ("slow", "takes more than ~30 s")]:
        config.addinivalue_line("markers", f"{name}: {what}")


def pytest_collection_modifyitems(config, items):
    """A test that uses a packing fixture needs YADE, whether or not it says so."""
    for item in items:
        if YADE_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.requires_yade)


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


def femx(*args, ok=True):
    """The femxdem command in a subprocess; asserts exit 0 unless ``ok=False``."""
    exe = str(Path(sys.executable).with_name("femxdem"))
    r = subprocess.run([exe, *map(str, args)], capture_output=True, text=True, timeout=900)
    if ok:
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


@pytest.fixture(scope="session")
def ensemble(tmp_path_factory, packing_cache):
    """The perturbed ensemble (``femxdem ensemble``: 4 members, none kept out) of the small
    scene of tests/test_coupled_run.py, its first two load steps (up to the peak: a perturbed
    member of its three steps stops in the third, 60-particle RVEs past the peak): (folder
    holding ens/, scene)."""
    from test_coupled_run import scene
    d = tmp_path_factory.mktemp("ensemble")
    sc = scene(d, strain=0.004, steps=2, backend="local", workers=2)
    r = femx("ensemble", sc, "--members", "4", "--extra", "0", "--out", d / "ens")
    assert (d / "ens" / "ensemble.json").exists(), r.stdout
    return d, sc
