# `make run` and `make test` install whatever is missing first (Debian's YADE, a venv
# from Debian's own python3, the project), then run.
SHELL := /bin/bash
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.femxdem-installed
SUDO  := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
SCENE ?= studies/scenes/default.toml
OUT   ?= runs/default

.PHONY: run test test-fast install system bench clean-venv

run: $(STAMP)
	$(VENV)/bin/femxdem run $(SCENE) --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

# what needs no DEM, no MPI, no torch and no long run: the FEM, scenes, schema, layering (< 1 min)
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not requires_yade and not requires_mpi and not requires_torch and not slow" $(PYTEST_ARGS)

install: $(STAMP)

# Debian packages: YADE (built for /usr/bin/python3), Open MPI, venv support.
system:
	@if ! dpkg -s python3-yade openmpi-bin python3-venv >/dev/null 2>&1; then \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq yade python3-yade openmpi-bin python3-venv >/dev/null; \
	fi

$(PY): | system
	/usr/bin/python3 -m venv $(VENV)

# torch first and pinned: the CPU wheel on this machine, so no range pulls a CUDA build.
$(STAMP): pyproject.toml | $(PY)
	$(MAKE) system
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev,surrogate]'
	touch $(STAMP)

# the RVE engine, the FEM and the coupled solver's levers (python -m studies.bench --help: all of them)
bench: $(STAMP)
	$(PY) -m studies.bench rve fem coupled --steps 10

clean-venv:
	rm -rf $(VENV)
