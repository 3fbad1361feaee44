# The two README commands: `make run` starts the service, `make test` runs the whole suite.
# Each builds or refreshes the virtual environment in .venv from requirements.lock first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.react-sg-installed
HOST_PYTHON ?= python3

.PHONY: run test lint typecheck pytest venv

venv: $(STAMP)

# A venv cut off half-built (Ctrl-C during the first install) may lack pip: it is made again.
$(STAMP): requirements.lock pyproject.toml clients/pyproject.toml
	$(PY) -m pip --version >/dev/null 2>&1 || { rm -rf $(VENV) && $(HOST_PYTHON) -m venv $(VENV); }
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e ./clients -e .
	bash scripts/ensure-three.sh
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/react-sg serve $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

pytest: $(STAMP)
	bash scripts/ensure-chromium.sh
	bash scripts/ensure-three.sh
	$(VENV)/bin/pytest $(PYTEST_ARGS)

test: lint typecheck pytest
