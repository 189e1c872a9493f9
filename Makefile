# The README's two commands: `make demo` and `make test`. Both create the venv they need.
# `make demo` runs the quick studio size (minutes); `make demo DEMO_SIZE=demo` the full 8-camera demo.
# Developers: `make lint` (ruff + mypy, settings in pyproject.toml), `make test-fast` (the suite without bpy).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_SIZE ?= quick
DEMO_OUT ?= demo_out/$(DEMO_SIZE)
DEMO_ARGS ?=

.PHONY: demo test test-fast lint venv clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test,lint]"
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(PY) scripts/demo.py --out $(DEMO_OUT) --size $(DEMO_SIZE) $(DEMO_ARGS)

test: venv
	$(PY) -m pytest -q

# Everything but the tests marked `bpy` (Blender/Cycles): the edit-test loop.
test-fast: venv
	$(PY) -m pytest -q -m "not bpy"

lint: venv
	$(PY) -m ruff check .
	$(PY) -m mypy

clean:
	rm -rf $(VENV) demo_out build .pytest_cache
