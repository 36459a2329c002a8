# Two entry points: `make serve` (the service on the embedded default) and `make test`.
# Both bootstrap .venv themselves on a fresh machine with Python 3.11 and the package registries.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install serve test lint bench clean lock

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
	rm -rf $(VENV) .pytest_cache
