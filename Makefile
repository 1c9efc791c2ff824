# Two commands set everything up on a fresh machine: `make serve` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# Where `make serve` listens: `make serve PORT=9000 HOST=0.0.0.0`.
PORT   ?= 8765
HOST   ?= 127.0.0.1
NPM    ?= npm
# npm ci writes this last: it is newer than the lockfile once three.js is installed.
VIEWER_MODULES := viewer/node_modules/.package-lock.json

.PHONY: serve test lint bench performance soak fuzz mutate container-test clean viewer

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test,report]'
	touch $(STAMP)

# The browser viewer's modules (three.js) from viewer/package-lock.json. --prefer-offline takes
# them from npm's cache when it has them, so a machine that installed once needs no network.
# clients/js has no dependencies (Node's own WebSocket): nothing to install there.
$(VIEWER_MODULES): viewer/package-lock.json
	cd viewer && $(NPM) ci --prefer-offline --no-audit --no-fund

# Without npm, or when npm ci fails, the server still runs: only GET / says what is missing.
viewer:
	@if ! command -v $(NPM) >/dev/null 2>&1; then \
	  echo "make: npm not found: no browser viewer (install Node.js and npm; Debian: apt-get install nodejs npm)"; \
	elif ! $(MAKE) --no-print-directory $(VIEWER_MODULES); then \
	  echo "make: npm ci in viewer/ failed: no browser viewer"; \
	fi

serve: $(STAMP) viewer
	$(BIN)/gaze-realizer serve --host $(HOST) --port $(PORT)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint viewer
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/gaze-realizer bench

# Every benchmark in turn, written to docs/performance.md with the machine it ran on.
performance: $(STAMP)
	$(BIN)/gaze-realizer performance --out docs/performance.md

# A longer fuzz than make test's (tests/test_server_fuzz.py; docs/limits.md).
FUZZ_EXAMPLES ?= 5000
fuzz: $(STAMP)
	GAZE_REALIZER_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(BIN)/python -m pytest -q -s tests/test_server_fuzz.py

# A soak (not part of `make test`): a server process under a mixed load on loopback for
# SOAK_MINUTES; it fails on RSS growth over 1 MB/min after the warm-up, on an accepted block
# without exactly one end, and on healthy subscribers under 58 frames/s (docs/operations.md).
SOAK_MINUTES ?= 10
soak: $(STAMP)
	$(BIN)/gaze-realizer soak --minutes $(SOAK_MINUTES)

# Mutation testing (not part of `make test`): mutmut mutates the modules whose mutant names
# match MUTATE (module path, then the function) and runs the tests that call each mutant.
# A subset per run keeps it bounded; `make mutate MUTATE='gaze.*'` takes all of gaze/.
MUTATE ?= gaze.limits.* gaze.motion.* bml.schedule.* bml.syncref.* realizer.blocks.* realizer.director.*
# The mutated copy lives in mutants/, whose parent is this checkout: the tests' shared/ is
# the one beside the checkout.
mutate: export GAZE_REALIZER_SHARED ?= $(abspath ../shared)
mutate: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,mutate]'
	rm -rf mutants
	$(BIN)/mutmut run --max-children 2 $(foreach m,$(MUTATE),'$(m)')
	$(BIN)/mutmut results

# Builds docker/Dockerfile on a Debian base bootstrapped here (or on BASE=image), runs it and
# checks it: as root, with buildah, mmdebstrap and runc (docker/container_test.py). Not in `test`.
container-test: $(STAMP)
	$(BIN)/python docker/container_test.py $(if $(BASE),--base '$(BASE)')

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache mutants
