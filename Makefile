# Set-up and the two jobs of the README. Needs only Python 3.11 on the machine.
PYTHON ?= python3.11
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
E2DATA  = $(VENV)/bin/e2data
STORE  ?= store.zarr
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test install install-dev venv clean bench

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip

venv: $(VENV)/bin/python

# torch is pinned to the CPU wheel (any other spec pulls a multi-GB CUDA build); install it first.
install: venv
	$(PIP) install -q -e ".[metaworld]"

install-dev: venv
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -c constraints.txt -e ".[all,libero]"

# The main job end to end: real Meta-world demonstrations -> store -> validate -> info.
demo: install
	$(E2DATA) convert metaworld --tasks pick-place-v3,drawer-open-v3 --episodes 3 \
	    --cameras corner,corner2,gripperPOV --size 128 --out $(STORE)
	$(E2DATA) validate --store $(STORE)
	$(E2DATA) info --store $(STORE)

# Everything the tests need, then all of them (LIBERO tests included).
test: install-dev
	$(VENV)/bin/pytest -q -n 2 --dist loadfile

bench: install-dev
	$(PY) benchmarks/bench_read.py

clean:
	rm -rf $(VENV) $(STORE) .pytest_cache
