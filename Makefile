PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Where `make demo` leaves its model; mtt-run finds it there when no --model is given.
MTT_HOME ?= $(HOME)/.cache/mtt
export MTT_HOME
DEMO_MODEL := $(MTT_HOME)/demo-model
DEMO_DIR := demo_out
# The committed demo checkpoint (quarter width, trained on generated sequences and real imagery:
# weights/README.md)
DEMO_WEIGHTS := weights/demo.pt
# The demo weights' tracking constants are mtt-export's preset `demo` (mtt_export/presets.py:
# what it sets and why; weights/README.md: how they were chosen).
PRESETS_SOURCE := mtt_export/presets.py
# A short real clip of make data's test split, shipped in demo/ (its source and licence:
# demo/README.md), and its hand-marked key frames (benchmarks/marked/README.md).
DEMO_REAL := demo/cup.mp4
DEMO_REAL_GT := benchmarks/marked/cup.mp4.gt.txt
# Phases 1 to 3 of weights/demo.pt: the first 800 steps of a 3000-step schedule on
# the base sequences, then 1200 steps from there on the uav mix (tiny targets, blur, darkness,
# full occlusion, leaving the view) with a schedule that continues the first one's lr, then 400
# steps with a wide crop scale error.
TRAIN_ARGS := --steps 3000 --stop-after 800 --batch 8 --width 0.25 --seed 0 --crops centred
TRAIN2_ARGS := --mix uav --steps 1200 --batch 8 --width 0.25 --seed 1 --lr-start 5e-3 \
	--lr-end 5e-4
# A third phase widens the crop scale error so that the network measures the target's size
# instead of reading it off the crop's scale (which, in tracking, inflated every box).
TRAIN3_ARGS := --mix uav --steps 400 --batch 8 --width 0.25 --seed 2 --lr-start 3e-3 \
	--lr-end 3e-4 --scale-jitter 0.4
# A fourth phase adds real imagery (make data's train split): half the sequences are real
# cut-outs over real photographs and video frames, a tenth are still pairs of one photograph.
TRAIN4_ARGS := --mix uav --real-share 0.5 --still-share 0.1 --steps 4000 --batch 8 --width 0.25 \
	--seed 3 --lr-start 3e-3 --lr-end 3e-4 --scale-jitter 0.4
# A fifth phase raises the real share to 0.7 at a lower learning rate.
TRAIN5_ARGS := --mix uav --real-share 0.7 --still-share 0.1 --steps 2500 --batch 8 --width 0.25 \
	--seed 4 --lr-start 1.5e-3 --lr-end 1.5e-4 --scale-jitter 0.4
# A sixth phase: 80 % real, a wider crop scale error, and a quarter of the real sequences with a
# large target in a small frame (on real imagery the size answer followed the crop's scale).
TRAIN6_ARGS := --mix uav --real-share 0.8 --still-share 0.1 --large-target-share 0.25 \
	--steps 3000 --batch 8 --width 0.25 --seed 5 --lr-start 2e-3 --lr-end 2e-4 --scale-jitter 0.6
# A seventh phase: the same mix, the crop scale error up to e^0.7, a lower learning rate.
TRAIN7_ARGS := --mix uav --real-share 0.8 --still-share 0.1 --large-target-share 0.25 \
	--steps 1500 --batch 8 --width 0.25 --seed 6 --lr-start 1.5e-3 --lr-end 1.5e-4 --scale-jitter 0.7
# KCF and CSRT live in opencv-contrib-python-headless, which installs the same `cv2` module as
# the runtime's opencv-python-headless: the two must not share a venv, so rivals get their own.
BENCH_VENV := .venv-bench
BENCH_STAMP := $(BENCH_VENV)/.installed
EVAL_DIR := eval_out

.PHONY: install test lint demo eval eval-lt eval-marked bench bench-env train-demo tau-ablation data clean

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

# Real imagery (photographs, videos, photographed cutouts) from Debian packages into
# $(MTT_HOME)/data, with its manifest (docs/real-data.md); a second run downloads nothing.
# The real-val and real suites of mtt-eval need it.
data: install
	$(BIN)/mtt-data fetch

# The committed demo weights, exported, and run on a held-out generated clip (its seed is
# outside the training range), with the accuracy against the clip's ground truth, then on the
# real cup clip from its first key frame's box, scored on its marked key frames (mtt-run --gt
# leaves the unmarked NaN rows out). Needs no make data.
demo: install
	mkdir -p $(DEMO_DIR) $(MTT_HOME)
	$(BIN)/mtt-export $(DEMO_WEIGHTS) $(DEMO_MODEL) --force --preset demo
	$(BIN)/mtt-clip $(DEMO_DIR)/clip.mp4 --frames 150 --seed 900002 > $(DEMO_DIR)/init.txt
	@echo "== a generated clip (seed 900002, never seen in training), scored on every frame"
	$(BIN)/mtt-run $(DEMO_DIR)/clip.mp4 --init "$$(cat $(DEMO_DIR)/init.txt)" \
		--output $(DEMO_DIR)/boxes.txt --json $(DEMO_DIR)/track.json \
		--save-video $(DEMO_DIR)/tracked.mp4 --gt $(DEMO_DIR)/clip.mp4.gt.txt
	@echo "== real footage: $(DEMO_REAL) (test split), scored on its 22 hand-marked key frames"
	$(BIN)/mtt-run $(DEMO_REAL) --init "$$(head -n 1 $(DEMO_REAL_GT))" --gt $(DEMO_REAL_GT) \
		--output $(DEMO_DIR)/cup_boxes.txt --json $(DEMO_DIR)/cup_track.json \
		--save-video $(DEMO_DIR)/cup_tracked.mp4

# Retrain the demo checkpoint from scratch (seeded) into demo_out/train7/model.pt; the real-imagery
# phases (they need make data) resume where they stopped.
train-demo: install data
	$(BIN)/mtt-train $(DEMO_DIR)/train $(TRAIN_ARGS) --no-resume
	$(BIN)/mtt-train $(DEMO_DIR)/train2 --init-from $(DEMO_DIR)/train/model.pt $(TRAIN2_ARGS) \
		--no-resume
	$(BIN)/mtt-train $(DEMO_DIR)/train3 --init-from $(DEMO_DIR)/train2/model.pt $(TRAIN3_ARGS) \
		--no-resume
	$(BIN)/mtt-train $(DEMO_DIR)/train4 --init-from $(DEMO_DIR)/train3/model.pt $(TRAIN4_ARGS)
	$(BIN)/mtt-train $(DEMO_DIR)/train5 --init-from $(DEMO_DIR)/train4/model.pt $(TRAIN5_ARGS)
	$(BIN)/mtt-train $(DEMO_DIR)/train6 --init-from $(DEMO_DIR)/train5/model.pt $(TRAIN6_ARGS)
	$(BIN)/mtt-train $(DEMO_DIR)/train7 --init-from $(DEMO_DIR)/train6/model.pt $(TRAIN7_ARGS)
	@echo "to use it: cp $(DEMO_DIR)/train7/model.pt $(DEMO_WEIGHTS) && make demo"

$(BENCH_STAMP): pyproject.toml
	$(PY) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/pip install -q --upgrade pip
	$(BENCH_VENV)/bin/pip install -q --no-deps -e .
	$(BENCH_VENV)/bin/pip install -q 'numpy>=1.24' 'onnxruntime>=1.17' 'click>=8.1' \
		'matplotlib>=3.7' 'opencv-contrib-python-headless>=5,<6'
	touch $(BENCH_STAMP)

bench-env: $(BENCH_STAMP)

$(DEMO_MODEL)/manifest.json: $(DEMO_WEIGHTS) $(PRESETS_SOURCE) Makefile | $(STAMP)
	mkdir -p $(MTT_HOME)
	$(BIN)/mtt-export $(DEMO_WEIGHTS) $(DEMO_MODEL) --force --preset demo

# The held-out benchmarks: `real` (32 sequences of real imagery from sources training never
# sees; make data) and `real-96` (the same conditions six times over, beside CSRT), then the
# generated `uav` (12 sequences) and `uav-test` (the same conditions on 36 other seeds; seeds in
# mtt_runtime/evaluation/suite.py), each through mtt-eval, then the OpenCV rivals through the
# same harness; tables and plots go to benchmarks/results/real/, real-96/, benchmarks/results/
# (uav) and benchmarks/results/uav-test/. Last, where MT-Track's box error comes from on each
# (its network's own centre bias, and oracle AUCs with the true size or centre): box_error.md
# beside them.
eval: install data $(BENCH_STAMP) $(DEMO_MODEL)/manifest.json
	$(BIN)/mtt-eval --suite real --model $(DEMO_MODEL) --out $(EVAL_DIR)/real
	$(BENCH_VENV)/bin/python -m benchmarks.rivals --suite real --trackers MIL,KCF,CSRT \
		--with MT-Track=$(EVAL_DIR)/real --work $(EVAL_DIR)/real/rivals \
		--out benchmarks/results/real
	$(BIN)/python -m benchmarks.paired --suite real --with CSRT=$(EVAL_DIR)/real/rivals/CSRT \
		--with MT-Track=$(EVAL_DIR)/real --metric success_auc --metric precision \
		--out benchmarks/results/real/paired_csrt.md
	$(BIN)/mtt-eval --suite real-96 --model $(DEMO_MODEL) --out $(EVAL_DIR)/real-96
	$(BENCH_VENV)/bin/python -m benchmarks.rivals --suite real-96 --trackers CSRT \
		--with MT-Track=$(EVAL_DIR)/real-96 --work $(EVAL_DIR)/real-96/rivals \
		--out benchmarks/results/real-96
	$(BIN)/python -m benchmarks.paired --suite real-96 \
		--with CSRT=$(EVAL_DIR)/real-96/rivals/CSRT --with MT-Track=$(EVAL_DIR)/real-96 \
		--metric success_auc --metric precision --out benchmarks/results/real-96/paired_csrt.md
	$(BIN)/mtt-eval --suite uav --model $(DEMO_MODEL) --out $(EVAL_DIR)
	$(BENCH_VENV)/bin/python -m benchmarks.rivals --suite uav --trackers MIL,KCF,CSRT \
		--with MT-Track=$(EVAL_DIR) --work $(EVAL_DIR)/rivals --out benchmarks/results
	$(BIN)/mtt-eval --suite uav-test --model $(DEMO_MODEL) --out $(EVAL_DIR)/uav-test
	$(BENCH_VENV)/bin/python -m benchmarks.rivals --suite uav-test --trackers MIL,KCF,CSRT \
		--with MT-Track=$(EVAL_DIR)/uav-test --work $(EVAL_DIR)/uav-test/rivals \
		--out benchmarks/results/uav-test
	$(BIN)/python -m benchmarks.box_error --suite uav --with MT-Track=$(EVAL_DIR) \
		--with CSRT=$(EVAL_DIR)/rivals/CSRT --model $(DEMO_MODEL) --out benchmarks/results --quiet
	$(BIN)/python -m benchmarks.box_error --suite uav-test --with MT-Track=$(EVAL_DIR)/uav-test \
		--with CSRT=$(EVAL_DIR)/uav-test/rivals/CSRT --model $(DEMO_MODEL) \
		--out benchmarks/results/uav-test --quiet
	$(MAKE) --no-print-directory eval-marked

# Real clips of make data's opencv-doc with the target marked by hand on every 10th frame
# (benchmarks/marked/README.md): two hand-held clips (cup, box) and three people cut out of
# vtest.avi who walk out of view and come back, their absent key frames marked. MT-Track with
# the presence rule (the demo-lt preset's) and without it (demo), and the OpenCV rivals, scored
# on the key frames: OPE, and the long-term figures on the absent ones.
MARKED_DIR := $(EVAL_DIR)/marked
MARKED_SOURCE := $(MTT_HOME)/data/opencv-doc/usr/share/doc/opencv-doc/opencv4/html
MARKED_VIDEOS := $(MTT_HOME)/data/opencv-doc/usr/share/doc/opencv-doc/examples/data
eval-marked: install data $(BENCH_STAMP) $(DEMO_MODEL)/manifest.json
	mkdir -p $(MARKED_DIR)/clips
	cp $(MARKED_SOURCE)/cup.mp4 $(MARKED_SOURCE)/box.mp4 benchmarks/marked/cup.* \
		benchmarks/marked/box.* $(MARKED_DIR)/clips/
	$(BIN)/python -m benchmarks.marked.cut $(MARKED_VIDEOS) $(MARKED_DIR)/clips
	$(BIN)/mtt-eval $(MARKED_DIR)/clips --layout video --model $(DEMO_MODEL) \
		--constant presence=1 --out $(MARKED_DIR)/lt
	$(BIN)/mtt-eval $(MARKED_DIR)/clips --layout video --model $(DEMO_MODEL) --out $(MARKED_DIR)/off
	$(BENCH_VENV)/bin/python -m benchmarks.rivals $(MARKED_DIR)/clips --layout video \
		--trackers MIL,KCF,CSRT --with MT-Track=$(MARKED_DIR)/lt \
		--with "MT-Track presence off=$(MARKED_DIR)/off" --work $(MARKED_DIR)/rivals \
		--out benchmarks/results/marked

# Long-term tracking: the suites where targets leave, are hidden or the camera cuts away and
# they come back (uav-lt generated, real-lt real imagery; make data), MT-Track with the presence
# rule (the demo-lt preset's) and without it (the demo preset), beside the OpenCV rivals' ok.
LT_DIR := $(EVAL_DIR)/lt
eval-lt: install data $(BENCH_STAMP) $(DEMO_MODEL)/manifest.json
	for suite in uav-lt real-lt; do \
		$(BIN)/mtt-eval --suite $$suite --model $(DEMO_MODEL) --constant presence=1 \
			--out $(LT_DIR)/$$suite && \
		$(BIN)/mtt-eval --suite $$suite --model $(DEMO_MODEL) --out $(LT_DIR)/$$suite-off && \
		$(BENCH_VENV)/bin/python -m benchmarks.rivals --suite $$suite --trackers MIL,KCF,CSRT \
			--with MT-Track=$(LT_DIR)/$$suite --with "MT-Track presence off=$(LT_DIR)/$$suite-off" \
			--work $(LT_DIR)/$$suite/rivals --out benchmarks/results/$$suite || exit 1; \
	done

# The paper's threshold analysis on the uav suite: memory update off, tau 1..5, and taus
# inside the range of confidences the demo weights give (weights/README.md).
TAUS := off,1,1.1,1.2,1.3,2,3,4,5
tau-ablation: install $(DEMO_MODEL)/manifest.json
	$(BIN)/python -m benchmarks.tau_ablation --suite uav --model $(DEMO_MODEL) --taus $(TAUS) \
		--work $(EVAL_DIR)/tau --out benchmarks/results

# Speed side by side on the full-size network (a quiet machine gives figures worth quoting);
# its summary table goes into docs/speed.md. Every precision variant of the demo model (its
# int8 graphs are mtt-export's default) is also scored on uav-test and real beside fp32.
bench: install data $(DEMO_MODEL)/manifest.json
	$(BIN)/python benchmarks/run_bench.py --out benchmarks/results --readme docs/speed.md \
		--accuracy $(DEMO_MODEL)

clean:
	rm -rf $(VENV) $(BENCH_VENV) build *.egg-info .pytest_cache $(DEMO_DIR) $(EVAL_DIR)
