PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint demo clean

install: $(STAMP)

# Re-install whenever the package metadata changes.
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[export,dev]'
	touch $(STAMP)

test: install
	$(BIN)/ruff check mtt_export mtt_runtime benchmarks tests
	$(BIN)/pytest -q

lint: install
	$(BIN)/ruff check mtt_export mtt_runtime benchmarks tests

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache demo_out
