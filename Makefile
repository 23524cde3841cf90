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
	@mkdir -p out
	$(VENV)/bin/rotclean clean samples/gltf/blender_03_animated_cube/animated_cube.gltf -o out/animated_cube.gltf --overwrite
	$(VENV)/bin/rotclean inspect out/animated_cube.gltf

test: $(STAMP) node_modules/.installed
	$(PY) -m pytest -q

bench: $(STAMP) node_modules/.installed
	$(PY) bench/core.py
