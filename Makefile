# Two commands do all set-up on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test test-all clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@echo "compiling the numba kernels (once: numba's cache keeps them)"
	$(PY) -c "import engine; print(f'compiled in {engine.warm_up():.1f} s')"
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/seamsim serve --host 127.0.0.1 --port 8000 --demo tshirt

test: $(STAMP)
	$(PY) -m pytest

test-all: $(STAMP)
	$(PY) -m pytest -m ""

clean:
	rm -rf $(VENV) build *.egg-info
