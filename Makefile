# The two commands of the README.  Both set everything up on a fresh machine
# (Python 3.11 and pip are all they need): a virtualenv in .venv with the project.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The viewer's browser tests drive Debian's chromium (never a browser download); the hardware
# tests run Hamlib's real rotctld/rotctl, the receivers load libiio and librtlsdr, and the compose
# test builds the image and runs compose.yaml with podman (runc, and debootstrap for its base image).
CHROMIUM ?= /usr/bin/chromium
DEBIAN_PACKAGES := chromium libhamlib-utils libiio0 librtlsdr0 podman runc debootstrap
DEBIAN_STAMP := /usr/bin/rotctld
PODMAN := /usr/bin/podman
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)

.PHONY: run test test-fast clean

run: $(VENV)/.installed
	$(BIN)/beamlock up

test: $(VENV)/.installed $(CHROMIUM) $(DEBIAN_STAMP) $(PODMAN)
	$(BIN)/python -m pytest -q -p no:cacheprovider

# The tests that need only Python: no Debian package, no network (`unshare -n make test-fast`
# passes), no process, and none of the slow ones (pyproject.toml's markers; tests/conftest.py
# fails a test that goes beyond Python without its marker).
FAST := not (e2e or hamlib or sdr_libs or net or process or slow)

test-fast: $(VENV)/.installed
	$(BIN)/python -m pytest -q -p no:cacheprovider -m "$(FAST)"

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

$(CHROMIUM) $(DEBIAN_STAMP) $(PODMAN):
	@command -v apt-get >/dev/null || { echo "the tests need Debian's $(DEBIAN_PACKAGES) (apt-get install $(DEBIAN_PACKAGES))"; exit 1; }
	$(SUDO) apt-get update -qq
	$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(DEBIAN_PACKAGES)

clean:
	rm -rf $(VENV) .beamlock sessions
