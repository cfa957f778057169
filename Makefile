# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Everything installs into the project's own virtual environment (.venv): the package
# `supervisor` shares its name with a well-known PyPI package, so never install this
# project into a shared site-packages.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
OUT    ?= out/demo

.PHONY: all venv test test-fast coverage mutation mutation-resume demo bench clean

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

# The safety code's coverage from its unit tests (tests/system/test_safety_coverage.py holds it
# at 100 % line and branch in `make test`); this prints the report.
SAFETY_SOURCES := supervisor.stop_start,supervisor.gate,ess.receive,ess.e2e
SAFETY_TESTS   := tests/ess/test_e2e.py tests/ess/test_receive.py tests/ess/test_receive_edges.py \
                  tests/ess/test_receive_hostile.py tests/supervisor/test_node_hostile.py \
                  tests/supervisor/test_ess_starter.py tests/supervisor/test_ess_limits.py \
                  tests/supervisor/test_ess_coverage.py tests/supervisor/test_gate.py tests/supervisor/test_persist.py tests/supervisor/test_ess_adopt.py \
                  tests/supervisor/stop_start/ tests/ess/receive_path/
coverage: $(STAMP)
	COVERAGE_FILE=out/.coverage $(PY) -m coverage run --branch --source=$(SAFETY_SOURCES) -m pytest -q -p no:cacheprovider $(SAFETY_TESTS)
	COVERAGE_FILE=out/.coverage $(PY) -m coverage report -m --fail-under=100

# Mutation testing of the same modules with mutmut ([tool.mutmut] in pyproject.toml); not part of
# `make test`.  From scratch; docs/MUTATION.md has the measured time, the figures per module and
# every survivor.  `make mutation MUTATION_CHILDREN=1` on a shared machine; `make mutation-resume`
# keeps mutants/ and reruns only what changed (mutmut 3 tracks changed functions and tests).
MUTATION_CHILDREN ?= 2
mutation: $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,mutation]'
	rm -rf mutants
	$(MAKE) mutation-resume
mutation-resume: $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,mutation]'
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(VENV)/bin/mutmut run --max-children $(MUTATION_CHILDREN)
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(VENV)/bin/mutmut results

demo: $(STAMP)
	$(VENV)/bin/ess demo --out $(OUT)

bench: $(STAMP)
	$(VENV)/bin/ess bench all

clean:
	rm -rf out .pytest_cache .hypothesis mutants
