# The README's two commands: `make demo` and `make test`. Both create the venv they need.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_SIZE ?= demo
DEMO_OUT ?= demo_out/$(DEMO_SIZE)

.PHONY: demo test venv clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(PY) scripts/demo.py --out $(DEMO_OUT) --size $(DEMO_SIZE)

test: venv
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) demo_out build .pytest_cache
