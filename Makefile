# Set-up and the two jobs of the README. Needs only Python 3.11 on the machine.
PYTHON ?= python3.11
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip
E2DATA  = $(VENV)/bin/e2data
STORE  ?= store.zarr
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test lint install install-dev venv clean bench venv-lerobot test-lerobot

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
	$(E2DATA) convert metaworld --tasks pick-place-v3,drawer-open-v3 --count 3 \
	    --cameras corner,corner2,gripperPOV --size 128 --out $(STORE)
	$(E2DATA) validate --store $(STORE)
	$(E2DATA) info --store $(STORE)

# Everything the tests need, then all of them (LIBERO tests and the real-lerobot check included).
test: install-dev venv-lerobot lint
	E2DATA_LEROBOT_PYTHON=$(LEROBOT_PY) $(VENV)/bin/pytest -q -n 2 --dist loadfile

# ruff (pinned in the dev extra; config in pyproject.toml): lint and format check, part of `make test`.
lint: install-dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# The real lerobot package (0.4.4, the newest for Python 3.11) in its own venv: it cannot share .venv
# (it pins torch < 2.11, torchvision < 0.26, rerun-sdk < 0.27). torchvision must match torch, and the only
# x86_64 pair on this machine's disk is torch 2.14.1 + torchvision 0.29.1, so lerobot goes in with --no-deps
# and its dataset dependencies are listed here; 0.29 has no video reader, so frames decode with torchcodec,
# which needs FFmpeg's shared libraries (Debian packages). numpy < 2.3: lerobot 0.4.4 breaks on 2.4.
LEROBOT_VENV ?= .venv-lerobot
LEROBOT_PY    = $(abspath $(LEROBOT_VENV))/bin/python
FFMPEG_LIBS = libavdevice59 libavfilter8 libavformat59 libavcodec59 libswscale6 libswresample4 libavutil57

$(LEROBOT_VENV)/bin/python:
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install -q torch==2.14.1 torchvision==0.29.1
	$(LEROBOT_VENV)/bin/pip install -q --no-deps lerobot==0.4.4
	$(LEROBOT_VENV)/bin/pip install -q "numpy>=1.26,<2.3" "datasets>=4,<5" "huggingface-hub>=0.34.2,<0.36" "av>=15,<16" \
	    "accelerate>=1.10,<2" "jsonlines>=4,<5" "packaging>=24.2,<26" "deepdiff>=7,<9" "termcolor>=2.4,<4" "draccus==0.10.0" \
	    "imageio[ffmpeg]>=2.34,<3" "einops>=0.8,<0.9" torchcodec==1.0.0 pandas pillow scipy

venv-lerobot: $(LEROBOT_VENV)/bin/python
	@ldconfig -p | grep -q libavformat.so.59 || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(FFMPEG_LIBS))

# lerobot's LeRobotDataset loads our exports (tests/test_lerobot_real.py alone; `make test` runs it too, and
# pytest without E2DATA_LEROBOT_PYTHON skips it).
test-lerobot: install-dev venv-lerobot
	E2DATA_LEROBOT_PYTHON=$(LEROBOT_PY) $(VENV)/bin/pytest -q tests/test_lerobot_real.py

bench: install-dev
	$(PY) benchmarks/bench_read.py

clean:
	rm -rf $(VENV) $(LEROBOT_VENV) $(STORE) .pytest_cache
