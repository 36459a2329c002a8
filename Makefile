# Two entry points: `make serve` (the service on the embedded default) and `make test`.
# Both bootstrap .venv themselves on a fresh machine with Python 3.11 and the package registries.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install serve test lint fuzz bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# CPU build of torch first, so that the range in pyproject.toml installs nothing bigger
	$(BIN)/pip install --quiet "torch==2.13.0"
	$(BIN)/pip install --quiet -e ".[all]"
	touch $(STAMP)

install: $(STAMP)

serve: $(STAMP)
	$(BIN)/cadret serve

test: $(STAMP)
	$(BIN)/python -m pytest

# the long run of the probe suite: >= 5,000 schemathesis requests and 5,000 extreme-number bodies
# against a real server, 0 5xx expected (docs/RELIABILITY.md); `make test` runs a few hundred
fuzz: $(STAMP)
	CADRET_FUZZ_EXAMPLES=700 CADRET_FUZZ_NUMBERS=5000 nice $(BIN)/python -m pytest -s -p no:warnings tests/service/test_reliability_fuzz.py

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache
