# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

.PHONY: install demo test test-all lint bench
install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/sensiplan plan window --out out/window

test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadgroup -m "not slow" tests

test-all: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadgroup tests

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

# every benchmark that needs no input (the ring_* scripts analyse `sensiplan optimise` results)
BENCHMARKS := collision html_size nearest planners steering tubes verdict_memory iterations hard_scenes

bench: $(STAMP)
	for b in $(BENCHMARKS); do $(PY) benchmarks/$$b.py || exit 1; done
