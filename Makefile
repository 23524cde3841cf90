PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed-test

.PHONY: demo test bench venv node clean-out

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip

$(VENV)/.installed: $(PY) pyproject.toml
	$(PIP) install -q -e .
	touch $@

$(STAMP): $(PY) pyproject.toml
	$(PIP) install -q -e '.[test,plot,bench]'
	touch $@ $(VENV)/.installed

node_modules/.installed: package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $@

node: node_modules/.installed

demo: $(VENV)/.installed
	@rm -rf out/demo && mkdir -p out/demo
	$(VENV)/bin/rotclean inspect samples/usd/AnimatedTriangle/AnimatedTriangle.usdz
	$(VENV)/bin/rotclean clean samples/usd/AnimatedTriangle/AnimatedTriangle.usdz -o out/demo/AnimatedTriangle.usdz
	$(PY) samples/synth_gltf.py out/demo/synth
	$(VENV)/bin/rotclean clean out/demo/synth -o out/demo/clean
	$(VENV)/bin/rotclean check out/demo/AnimatedTriangle.usdz out/demo/clean

test: $(STAMP) node_modules/.installed
	$(PY) -m pytest -q

bench: $(STAMP) node_modules/.installed
	$(PY) bench/core.py
