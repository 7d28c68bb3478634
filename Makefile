# The two commands of the README.  Both set everything up on a fresh machine
# (Python 3.11 and pip are all they need): a virtualenv in .venv with the project.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: run test test-fast clean

run: $(VENV)/.installed
	$(BIN)/beamlock up

test: $(VENV)/.installed
	$(BIN)/python -m pytest -q -p no:cacheprovider

test-fast: $(VENV)/.installed
	$(BIN)/python -m pytest -q -p no:cacheprovider -m "not e2e"

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

clean:
	rm -rf $(VENV) .beamlock sessions
