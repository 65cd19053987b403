# Two-command quick start: `make demo` (set up + headline demo), `make test` (set up + test suite).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo

.PHONY: demo test docs bench experiments experiments-quick lint setup clean browser

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# One stamp per extra set, so `make test` after `make demo` installs only what is missing.
$(VENV)/.stamp-views: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e ".[views]"
	touch $@

$(VENV)/.stamp-all: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e ".[all]"
	touch $@

setup: $(VENV)/.stamp-all

demo: $(VENV)/.stamp-views
	JAXDMP_CACHE_DIR=$(CURDIR)/.jax_cache $(BIN)/jaxdmp demo --out $(OUT)

# Debian's chromium gives the web-view test a real headless browser; installed when missing
# and when we may (root, apt-get present). Without it that one test fails loudly.
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null); \
	  else echo "chromium missing: install Debian's chromium for the web-view test"; fi; }

# The documentation site into out/site (API reference from the docstrings; warnings are errors).
docs: $(VENV)/.stamp-all
	$(BIN)/mkdocs build --strict -q -d out/site

test: $(VENV)/.stamp-all browser
	$(BIN)/ruff check jaxdmp tests benchmarks experiments
	$(BIN)/mkdocs build --strict -q -d out/site
	$(BIN)/python -m pytest -n 2 -m "not experiments" tests
	JAXDMP_TEST_CODEGEN=default $(BIN)/python -m pytest -n 2 -m default_codegen tests
	$(BIN)/python -m pytest -n 2 -m experiments tests

bench: $(VENV)/.stamp-all
	$(BIN)/python -m benchmarks

# Every experiment of `jaxdmp experiment` into out/experiments/NAME (full: tens of minutes;
# quick: the smoke sizes). Before committing results: python -m experiments.check NAME.
experiments: $(VENV)/.stamp-all
	JAXDMP_CACHE_DIR=$(CURDIR)/.jax_cache $(BIN)/python -m jaxdmp experiment all

experiments-quick: $(VENV)/.stamp-all
	JAXDMP_CACHE_DIR=$(CURDIR)/.jax_cache $(BIN)/python -m jaxdmp experiment all --quick

clean:
	rm -rf $(VENV) out .jax_cache
