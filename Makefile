# Keyprint: `make run` does the main job on embedded defaults, `make test` runs the whole suite.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
SYSSTAMP := $(VENV)/.system-stamp

.PHONY: install system-deps run test test-fast bench lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

# Debian packages the tests need: Chromium for the browser tests, PrusaSlicer to compare slicers.
system-deps: $(SYSSTAMP)

$(SYSSTAMP): | $(STAMP)
	@if ! command -v chromium >/dev/null || ! command -v prusa-slicer >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium prusa-slicer >/dev/null; \
	  else echo "install chromium and prusa-slicer (Debian packages) for the full suite" >&2; fi; \
	fi
	@touch $(SYSSTAMP)

run: install
	$(PY) -m services.cli demo

test: install system-deps
	$(PY) -m pytest -q

test-fast: install
	$(PY) -m pytest -q -x -m "not slow and not browser"

bench: install system-deps
	$(PY) bench/run.py

lint: install
	$(VENV)/bin/ruff check shared services tests bench

clean:
	rm -rf data .pytest_cache build *.egg-info
