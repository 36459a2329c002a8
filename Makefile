# Two entry points: `make serve` (the service on the embedded default) and `make test`.
# Both bootstrap .venv themselves on a fresh machine with Python 3.11 and the package registries,
# and install the web page's JavaScript libraries (`make web`: npm ci in service/web) when npm is there.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
WEB := service/web
# npm ci writes this file last: the libraries of the lock file are installed
WEB_STAMP := $(WEB)/node_modules/.package-lock.json

.PHONY: install web serve test lint fuzz bench clean lock

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# CPU build of torch first, so that the range in pyproject.toml installs nothing bigger
	$(BIN)/pip install --quiet "torch==2.13.0"
	$(BIN)/pip install --quiet -e ".[all]"
	touch $(STAMP)

install: $(STAMP)

# three.js and swagger-ui-dist for /demo and /docs, served by the app from node_modules (no CDN);
# without npm the pages lack their scripts and the browser tests skip
$(WEB_STAMP): $(WEB)/package.json $(WEB)/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
		cd $(WEB) && npm ci --ignore-scripts --no-audit --no-fund \
		|| echo "npm ci failed (no registry?): /demo and /docs will lack their JavaScript"; \
	else echo "npm not found: /demo and /docs will lack their JavaScript (make web)"; fi

web: $(WEB_STAMP)

serve: $(STAMP) web
	$(BIN)/cadret serve

test: $(STAMP) web
	$(BIN)/python -m pytest

# the long run of the probe suite: >= 5,000 schemathesis requests and 5,000 extreme-number bodies
# against a real server, 0 5xx expected (docs/RELIABILITY.md); `make test` runs a few hundred
fuzz: $(STAMP)
	CADRET_FUZZ_EXAMPLES=700 CADRET_FUZZ_NUMBERS=5000 nice $(BIN)/python -m pytest -s -p no:warnings tests/service/test_reliability_fuzz.py

# requirements.lock, the image's exact dependencies with hashes (Dockerfile): pyproject.toml's
# service extra + requirements.in, for the image's Python 3.11 on x86_64 Linux; torch's CPU
# wheel from TORCH_FIND_LINKS (a local wheel folder where there is one). Existing pins stay;
# `make lock LOCK_ARGS=--upgrade` moves every package to its newest allowed version.
TORCH_FIND_LINKS ?= $(if $(wildcard /opt/wheels/torch-*.whl),/opt/wheels,https://download.pytorch.org/whl/cpu/torch/)
lock: $(STAMP)
	$(BIN)/uv pip compile pyproject.toml requirements.in --extra service --generate-hashes \
	    --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
	    --find-links $(TORCH_FIND_LINKS) --no-emit-find-links --native-tls \
	    --custom-compile-command "make lock" $(LOCK_ARGS) -o requirements.lock

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache $(WEB)/node_modules
