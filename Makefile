PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed-test

# Blender tests (tests/test_blender.py): bpy as a Python module in its own venv (the wheel
# needs Python 3.11 and pins numpy < 2). rotclean goes in WITHOUT usd-core (--no-deps + its
# pure-Python deps), as inside a DCC: rotclean then runs on Blender's bundled pxr.
BLENDER_PYTHON ?= python3.11
BPY_VERSION    := 4.5.17
BVENV          := .venv-blender
BPY            := $(BVENV)/bin/python
BSTAMP         := $(BVENV)/.installed-bpy-$(BPY_VERSION)

.PHONY: demo test bench venv node clean-out blender-venv

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip

$(VENV)/.installed: $(PY) pyproject.toml
	$(PIP) install -q -e .
	touch $@

$(STAMP): $(PY) pyproject.toml
	$(PIP) install -q -e '.[test,plot,bench,meshopt,dask]'
	touch $@ $(VENV)/.installed

node_modules/.installed: package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $@

node: node_modules/.installed

$(BSTAMP): pyproject.toml
	$(BLENDER_PYTHON) -m venv $(BVENV)
	$(BPY) -m pip install -q --upgrade pip
	$(BPY) -m pip install -q bpy==$(BPY_VERSION)
	$(BPY) -m pip install -q --no-deps -e .
	$(BPY) -m pip install -q 'pygltflib>=1.16' 'click>=8.1'
	$(BPY) -c "import importlib.util as u, sys; sys.exit('usd-core must not be in $(BVENV)' if u.find_spec('pxr') else 0)"
	$(BPY) -c "import bpy, pipeline; print('bpy', bpy.app.version_string)"
	touch $@

blender-venv: $(BSTAMP)

demo: $(VENV)/.installed
	@rm -rf out/demo && mkdir -p out/demo
	$(VENV)/bin/rotclean inspect samples/usd/AnimatedTriangle/AnimatedTriangle.usdz
	$(VENV)/bin/rotclean clean samples/usd/AnimatedTriangle/AnimatedTriangle.usdz -o out/demo/AnimatedTriangle.usdz
	$(PY) samples/synth_gltf.py out/demo/synth
	$(VENV)/bin/rotclean clean out/demo/synth -o out/demo/clean --report out/demo/report.html
	$(VENV)/bin/rotclean check out/demo/AnimatedTriangle.usdz out/demo/clean

test: $(STAMP) node_modules/.installed $(BSTAMP)
	$(PY) -m pytest -q

bench: $(STAMP) node_modules/.installed
	$(PY) bench/core.py
