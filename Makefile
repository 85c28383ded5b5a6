PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Where `make demo` leaves its model; mtt-run finds it there when no --model is given.
MTT_HOME ?= $(HOME)/.cache/mtt
export MTT_HOME
DEMO_MODEL := $(MTT_HOME)/demo-model
DEMO_DIR := demo_out

.PHONY: install test lint demo clean

install: $(STAMP)

# Re-install whenever the package metadata changes.
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[export,dev]'
	touch $(STAMP)

# pytest exits 5 when it collects no test: that is a failure here, never a pass.
test: install
	$(BIN)/ruff check mtt_export mtt_runtime benchmarks tests
	$(BIN)/pytest -q || { s=$$?; [ $$s -eq 5 ] && echo "pytest collected no tests" >&2; exit $$s; }

lint: install
	$(BIN)/ruff check mtt_export mtt_runtime benchmarks tests

# A seeded random-weight checkpoint, exported and run on a generated clip. The weights are
# untrained (a later issue ships trained ones): the box does not follow the target.
demo: install
	mkdir -p $(DEMO_DIR)
	$(BIN)/mtt-checkpoint random $(DEMO_DIR)/random.pt --seed 0
	$(BIN)/mtt-export $(DEMO_DIR)/random.pt $(DEMO_MODEL) --force
	$(BIN)/mtt-clip $(DEMO_DIR)/clip.mp4 --frames 60 --seed 5 > $(DEMO_DIR)/init.txt
	$(BIN)/mtt-run $(DEMO_DIR)/clip.mp4 --init "$$(cat $(DEMO_DIR)/init.txt)" \
		--output $(DEMO_DIR)/boxes.txt --json $(DEMO_DIR)/track.json \
		--save-video $(DEMO_DIR)/tracked.mp4 --gt $(DEMO_DIR)/clip.mp4.gt.txt

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache $(DEMO_DIR)
