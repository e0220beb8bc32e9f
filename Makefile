# Two commands on a fresh Debian machine: `make demo` and `make test`.
# Each runs `setup` first, which is idempotent.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.bouncecomp-installed
DEBS    := libegl1 libgl1-mesa-dri libosmesa6 libgomp1
TEST_DEBS := chromium
PYTEST_ARGS ?=
# Blender's Python module (bpy from PyPI) for the hand-off check, in its own venv: bpy 4.2 is built
# for Python 3.11 only, and its ~520 MB download is not for everyone.
BLENDER_PY ?= python3.11
BVENV   := .venv-blender
BSTAMP  := $(BVENV)/.bpy-installed

.PHONY: setup test-setup demo test test-slow test-blender bench doctor clean

# The project's bytecode is compiled here, not on each run: with PYTHONDONTWRITEBYTECODE set (CI, some
# studios) or a read-only checkout, Python would compile every module again at each start (about 0.2 s).
setup: $(STAMP)
	@$(VPY) -m compileall -q bouncecomp >/dev/null

$(STAMP): pyproject.toml Makefile
	@missing=""; for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi
	@[ -x $(VPY) ] || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q torch==2.13.0
	$(VPY) -m pip install -q -e '.[dev,usd]'
	$(VPY) -m pip install -q --no-deps pyrender==0.1.45
	@touch $(STAMP)

# The example's own rendered depth (file backend), a throw into the open floor, 3 s.
demo: setup
	$(VENV)/bin/bouncecomp examples/livingroom.png --ball tennis --depth examples/livingroom_depth.png \
	  --start 900,250 --start-depth 3.3 --speed 1.5 --aim 500,300 --duration 3 --out out

# The user-study page is tested in headless Chromium.
test-setup: setup
	@missing=""; for p in $(TEST_DEBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages for the tests:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

test: test-setup
	$(VPY) -m pytest -q $(PYTEST_ARGS)

test-slow: test-setup
	$(VPY) -m pytest -q -m slow $(PYTEST_ARGS)

# The --usd file imported into Blender (bpy 4.2, headless): the ball and the camera against trajectory.json.
test-blender: setup $(BSTAMP)
	$(VPY) -m pytest -q -m slow tests/test_blender.py $(PYTEST_ARGS)

$(BSTAMP):
	@[ -x $(BVENV)/bin/python ] || $(BLENDER_PY) -m venv $(BVENV)
	$(BVENV)/bin/python -m pip install -q --upgrade pip
	$(BVENV)/bin/python -m pip install -q bpy==4.2.0 numpy
	@touch $(BSTAMP)

bench: setup
	$(VPY) benchmarks/bench_pipeline.py

doctor: setup
	$(VENV)/bin/bouncecomp doctor

clean:
	rm -rf out .pytest_cache
