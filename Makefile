# The two commands of the README: `make demo` and `make test`.
# Each creates .venv when needed and installs what it needs into it.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out

.PHONY: demo test bench clean docs

# MkDocs plugins print banners about MkDocs 2 on every build; these turn them off.
export NO_MKDOCS_2_WARNING := 1
export DISABLE_MKDOCS_2_WARNING := true

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(VENV)/.stamp-core: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.stamp-test: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(VENV)/.stamp-core $@

$(VENV)/.stamp-docs: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e '.[docs]'
	touch $(VENV)/.stamp-core $@

demo: $(VENV)/.stamp-core
	@echo "stlqp paper all --out $(OUT): the paper's three scenarios, then the table of its claims (a progress bar per part on a terminal)"
	$(VENV)/bin/stlqp paper all --out $(OUT)

# Lint (ruff: rules and formatting), types (mypy), then the tests; tests/test_docs.py
# builds the documentation site with --strict (a dangling link fails).
test: $(VENV)/.stamp-test
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks
	$(VENV)/bin/mypy
	$(PY) -m pytest -q

bench: $(VENV)/.stamp-test
	$(PY) benchmarks/bench_step.py

# The documentation site, into site/ (offline; see mkdocs.yml).
docs: $(VENV)/.stamp-docs
	$(VENV)/bin/mkdocs build --strict -d site

clean:
	rm -rf $(OUT) .pytest_cache site
