# make demo: the main job on the built-in simulated rig, no hardware.
# make test: make lint beside the whole test suite, against the simulated bus.
# make test-fast: the inner loop: the tests not marked e2e, browser or slow, no lint.
# Both run the tests in TEST_WORKERS processes (pytest-xdist; a file's tests share one; 4:
# most tests wait on a simulated wire or a child, so four keep two cores busy);
# TEST_WORKERS=0 runs them in this one.
# make lint: ruff, the import contracts (lint-imports) and the type checker (mypy).
# make stage-picture: docs/stage.png made anew from a real run of the stage.
# Each creates .venv and installs what it needs first.
PYTHON ?= python3
# Python writes its bytecode caches here even where the environment switches that off:
# the suite starts ~700 interpreters, which then compile each of our modules once, not
# each time, and pytest keeps its rewritten test modules.
unexport PYTHONDONTWRITEBYTECODE
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_WORKERS ?= 4
PYTEST := $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadscope --no-loadscope-reorder

.PHONY: demo test test-fast lint bench clean browser stage-picture

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11) and "spatialkey needs Python >= 3.11")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,demo]'
	touch $@

demo: $(STAMP)
	$(BIN)/spatialkey demo

# The lint runs beside the tests (it is about 10 s of one core, most of it mypy), and
# says its findings after them; either failing fails `make test`.
test: $(STAMP) browser
	@$(MAKE) --no-print-directory lint > $(VENV)/lint.log 2>&1 & lint=$$!; \
	  $(PYTEST); tests=$$?; \
	  wait $$lint; linted=$$?; cat $(VENV)/lint.log; \
	  [ $$linted -eq 0 ] || echo "make test: the lint failed (above)"; \
	  [ $$tests -eq 0 ] && [ $$linted -eq 0 ]

test-fast: $(STAMP)
	$(PYTEST) -m "not e2e and not browser and not slow"

# Debian's packages the tests use: Chromium for the stage's browser tests (never a downloaded
# build), PortAudio for sound, libltc for timecode, espeak-ng and sox to make speech. Installed
# here as root where apt is, in one go; else the tests that need one skip, saying which.
SYSTEM_PACKAGES := chromium libportaudio2 libltc11 espeak-ng sox
browser:
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	  [ -z "$$missing" ] || \
	  { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	    echo "make: installing" $$missing "for the tests" && \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; } || \
	  echo "make: missing" $$missing"; the tests that need them will skip (apt-get install" $$missing")"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/spatialkey bench

# docs/stage.png, from a real run of the stage (perform --sim --view, headless Chromium).
stage-picture: $(STAMP) browser
	$(BIN)/python -m driver.stage.picture docs/stage.png

clean:
	rm -rf $(VENV) build *.egg-info
