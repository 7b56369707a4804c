# The two commands of the README: `make demo` and `make test`.
# Each creates .venv when needed and installs what it needs into it.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out

.PHONY: demo test bench clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(VENV)/.stamp-core: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.stamp-test: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(VENV)/.stamp-core $@

demo: $(VENV)/.stamp-core
	$(VENV)/bin/stlqp paper all --out $(OUT)

test: $(VENV)/.stamp-test
	$(PY) -m pytest -q

bench: $(VENV)/.stamp-test
	$(PY) benchmarks/bench_step.py

clean:
	rm -rf $(OUT) .pytest_cache
