# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Everything installs into the project's own virtual environment (.venv): the package
# `supervisor` shares its name with a well-known PyPI package, so never install this
# project into a shared site-packages.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
OUT    ?= out/demo

.PHONY: all venv test test-fast demo bench clean

all: test

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "Python >= 3.11 is required (found " + sys.version.split()[0] + ")")'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest

test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow"

demo: $(STAMP)
	$(VENV)/bin/ess demo --out $(OUT)

bench: $(STAMP)
	$(VENV)/bin/ess bench all

clean:
	rm -rf out .pytest_cache .hypothesis
