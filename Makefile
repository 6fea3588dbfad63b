# bopdist-eval: `make install` sets everything up on a fresh machine, `make test` runs the suite.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
BOP_PATH ?= $(abspath ../shared/data/bop)
RESULTS ?= ../shared/data/results/tless

.PHONY: install system-packages test test-slow bench bench-corr2distrib score data data-test eval ablation train train-synth train-synth-s5 train-synth-s6 train-cpu64 train-tless eval-tless sensitivity clean

install: system-packages $(VENV)/.installed

# System packages the toolkit needs: Python's venv, EGL + Mesa (llvmpipe) for headless rendering
# (bopdist_eval/render, `bopdist gt-info`), pdflatex (LaTeX tables) and chromium (the HTML report's browser test).
# apt-get runs only when something is missing.
GL_PACKAGES := libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri
# pdflatex with booktabs, xcolor and colortbl: `bopdist tables` writes LaTeX that the tests compile.
LATEX_PACKAGES := texlive-latex-base texlive-latex-recommended texlive-latex-extra
# A headless browser for the HTML report's browser test (tests/report/test_report_html_browser.py; skipped without
# one). Debian's chromium: about 30 s and 230 MB of packages (400 MB installed), measured on bookworm.
BROWSER_PACKAGES := chromium
system-packages:
	@if ! $(PYTHON) -c "import venv, ensurepip" >/dev/null 2>&1; then \
		if command -v apt-get >/dev/null 2>&1; then \
			apt-get update -qq && apt-get install -y -qq python3-venv; \
		else echo "install Python's venv module (python3-venv)"; exit 1; fi; \
	fi
	@if ! command -v pdflatex >/dev/null 2>&1; then \
		if command -v apt-get >/dev/null 2>&1; then \
			echo "installing $(LATEX_PACKAGES) (pdflatex, for the LaTeX tables' test)"; \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
				$(LATEX_PACKAGES); \
		else echo "no pdflatex and no apt-get: the LaTeX tables' compile test will be skipped"; fi; \
	fi
	@browser=$$(command -v chromium || command -v chromium-browser || command -v google-chrome || true); \
	if [ -z "$$browser" ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing $(BROWSER_PACKAGES) (a headless browser, for the HTML report's browser test)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
			$(BROWSER_PACKAGES) || echo "could not install $(BROWSER_PACKAGES)"; \
		browser=$$(command -v chromium || true); \
	fi; \
	if [ -n "$$browser" ]; then echo "headless browser: $$($$browser --version 2>/dev/null || echo $$browser)"; \
	else echo "no chromium (and no apt-get to install it): the HTML report's browser test will be skipped"; fi
	@if ! command -v dpkg >/dev/null 2>&1; then \
		echo "no dpkg: not checking for $(GL_PACKAGES) (rendering needs libEGL and Mesa)"; \
	else \
		missing=""; for package in $(GL_PACKAGES); do \
			dpkg -s $$package 2>/dev/null | grep -q '^Status: install ok installed' || missing="$$missing $$package"; \
		done; \
		if [ -n "$$missing" ]; then \
			echo "installing$$missing (EGL/Mesa, for rendering)"; \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
		fi; \
	fi

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# torch first, pinned: this version's CPU wheel is local; an unpinned torch pulls a 5 GB CUDA build.
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[test,cluster]'
	# The pose-distance kernels (numba), compiled once into numba's cache: no scoring run waits for them.
	$(PY) -c "from bopdist_eval.metrics.pose_distances import compile_kernels; compile_kernels()"
	$(PY) -c "from methods.corr2distrib.inference import compile_kernels; compile_kernels()"
	touch $@

# One pytest worker per core (pytest-xdist): the suite is about 10 CPU minutes, most of it end-to-end runs.
test: install
	$(PY) -m pytest -q -n auto

# Slow end-to-end checks (not part of `make test`).
test-slow: install
	$(PY) -m pytest -q -n auto -m slow

bench: install
	$(PY) bench/bench_score_slice.py
	$(PY) bench/bench_distribution.py

# Corr2Distrib on the synthetic test split (GT crops, BOP-Distrib GT): quality per object and time per
# stage against its single-pose baseline, then against its stage-1 oracles (which output limits it).
bench-corr2distrib: data-test
	$(PY) bench/bench_corr2distrib.py --bop-path $(DATA_ROOT)
	$(PY) bench/bench_corr2distrib_oracle.py --bop-path $(DATA_ROOT)

# Score the real T-LESS slice submissions (../shared) and print the leaderboard.
score: install
	$(VENV)/bin/bopdist score $(RESULTS) --bop-path $(BOP_PATH) --lenient --out results/slice-bop19

# The bundled synthetic dataset (BOP layout) in $(DATA_ROOT)/synth; PRESET=tiny|default|large.
DATA_ROOT ?= data/bop
PRESET ?= default
data: install
	$(VENV)/bin/bopdist synth --preset $(PRESET) --out $(DATA_ROOT)

# The synthetic test split alone (what `make eval` needs), with its BOP-Distrib GT: candidate
# symmetries of the 8 objects, then the image-wise GT distributions. Each step skips finished work.
data-test: install
	$(VENV)/bin/bopdist synth --preset $(PRESET) --splits test --out $(DATA_ROOT)
	$(VENV)/bin/bopdist symmetries --dataset synth --bop-path $(DATA_ROOT) --quiet
	$(VENV)/bin/bopdist annotate --dataset synth --bop-path $(DATA_ROOT)

# Run a registered method (package methods/) on the synthetic test split and score it (GT crops,
# BOP-Distrib GT). Corr2Distrib uses the bundled weights (methods/corr2distrib/weights/).
METHOD ?= corr2distrib
eval: data-test
	$(VENV)/bin/bopdist eval --method $(METHOD) --dataset synth --bop-path $(DATA_ROOT)

# The paper's one-at-a-time ablation of Corr2Distrib on the synthetic test split, then the tables
# and figures (results/tables, results/figures) with the published rows.
ablation: data-test
	$(VENV)/bin/bopdist sweep --method corr2distrib --dataset synth --bop-path $(DATA_ROOT) --grid paper \
		--out results/ablation
	$(VENV)/bin/bopdist tables results/ablation/k=2_tau_corr=0.65_tau_dens=10_tau_score=0.9 \
		--label results/ablation/k=2_tau_corr=0.65_tau_dens=10_tau_score=0.9=corr2distrib \
		--sweep results/ablation --reported --out results

# Reproduce the bundled Corr2Distrib weights: the `cpu-v1` preset (96 px, one shared head) on the synthetic
# training split (5,000 steps, about an hour and a quarter on one core), then 9,000 more steps started from it
# with a schedule of their own (lr 3e-3, another seed, 2 threads: about an hour and a half), then 4,000 steps
# with the smoothness term on the keys' local frames (frame_smooth_weight; lr 2e-3, seed 2, one thread: about
# 70 min; those 18,000 steps are committed as SYNTH_STEP18000, the weights bundled until 2026-12-25), then
# `make train-synth`'s stage from them (26,000 steps, committed as SYNTH_STEP26000, bundled until 2026-12-25 too),
# then `make train-synth-s5`'s (34,000 steps, committed as SYNTH_STEP34000, bundled until 2026-12-25 too), then
# `make train-synth-s6`'s. Resumable: rerun to continue; a finished stage is skipped.
TRAIN_RUN := results/train/corr2distrib_synth_cpu
TRAIN_SYNTH = $(VENV)/bin/bopdist train --method corr2distrib --dataset synth --bop-path $(DATA_ROOT) --preset cpu-v1
SYNTH_STEP18000 := methods/corr2distrib/weights/synth-cpu-step18000.pt
SYNTH_STEP26000 := methods/corr2distrib/weights/synth-cpu-step26000.pt
SYNTH_STEP34000 := methods/corr2distrib/weights/synth-cpu-step34000.pt
SYNTH_WEIGHTS := methods/corr2distrib/weights/synth-cpu.pt
train: data
	$(TRAIN_SYNTH) --out $(TRAIN_RUN)
	$(TRAIN_SYNTH) \
		--param init=$(TRAIN_RUN)/model.pt --param steps=9000 --param lr=3e-3 --param seed=1 --param threads=2 \
		--out $(TRAIN_RUN)_cont
	$(TRAIN_SYNTH) \
		--param init=$(TRAIN_RUN)_cont/model.pt --param steps=4000 --param lr=2e-3 --param seed=2 --param threads=1 \
		--param frame_smooth_weight=1.0 --param frame_smooth_mm=5 --out $(TRAIN_RUN)_smooth
	$(MAKE) train-synth SYNTH_START=$(TRAIN_RUN)_smooth/model.pt SYNTH_RUN=$(TRAIN_RUN)_smooth_fw3
	$(MAKE) train-synth-s5 SYNTH_S5_START=$(TRAIN_RUN)_smooth_fw3/model.pt SYNTH_S5_RUN=$(TRAIN_RUN)_smooth_fw3_s5
	$(MAKE) train-synth-s6 SYNTH_S6_START=$(TRAIN_RUN)_smooth_fw3_s5/model.pt SYNTH_S6_RUN=$(TRAIN_RUN)_smooth_fw3_s5_s6

# The fourth stage of the bundled weights, from the committed 18,000 steps (SYNTH_START; `make train` passes its
# own stage 3, the same recipe, and a run folder of its own, SYNTH_RUN: a run folder resumes only from the
# start it began with): 8,000 steps with a schedule of their own (lr 2e-3 cosine to 0, seed 3), fresh
# InfoNCE negatives at every step (negative_pool=0; the stages before drew them from a fixed pool), the frame
# loss at 3x its weight (frame_weight=3: the A/B in docs/corr2distrib.md), the smoothness term throughout.
# 65 min on one core (3,885 s; the other core partly busy). Its model.pt is SYNTH_STEP26000 (bundled until 2026-12-25).
# The recipe of stages 4-6: the smoothness term, fresh negatives at every step, the frame loss at 3x.
SYNTH_FRESH := --param threads=1 --param frame_smooth_weight=1.0 --param frame_smooth_mm=5 --param negative_pool=0 \
	--param frame_weight=3.0
SYNTH_START ?= $(SYNTH_STEP18000)
SYNTH_RUN ?= $(TRAIN_RUN)_fw3
train-synth: data
	$(TRAIN_SYNTH) \
		--param init=$(SYNTH_START) --param steps=8000 --param lr=2e-3 --param seed=3 \
		$(SYNTH_FRESH) \
		--out $(SYNTH_RUN)

# The fifth stage of the bundled weights, from the committed 26,000 steps (SYNTH_S5_START; `make train` passes its own):
# the same recipe again with a schedule of its own, lr 1e-3 cosine to 0, seed 4 (new batches and crops), the frame loss at 3x.
# 3,955 s on one core (0.49 s per step, the other core training too). Its model.pt is SYNTH_STEP34000 (bundled until
# 2026-12-25).
SYNTH_S5_START ?= $(SYNTH_STEP26000)
SYNTH_S5_RUN ?= $(TRAIN_RUN)_s5
train-synth-s5: data
	$(TRAIN_SYNTH) \
		--param init=$(SYNTH_S5_START) --param steps=8000 --param lr=1e-3 --param seed=4 \
		$(SYNTH_FRESH) \
		--out $(SYNTH_S5_RUN)

# The last stage of the bundled weights, from the committed 34,000 steps (SYNTH_S6_START; `make train` passes its own):
# 6,000 steps at half stage 5's peak learning rate (lr 5e-4 cosine to 0), seed 5, otherwise stage 5's recipe.
# 3,142 s on one core (0.52 s per step, the other core busy). Installs its model.pt as the bundled weights.
SYNTH_S6_START ?= $(SYNTH_STEP34000)
SYNTH_S6_RUN ?= $(TRAIN_RUN)_s6
train-synth-s6: data
	$(TRAIN_SYNTH) \
		--param init=$(SYNTH_S6_START) --param steps=6000 --param lr=5e-4 --param seed=5 \
		$(SYNTH_FRESH) \
		--out $(SYNTH_S6_RUN) --install $(SYNTH_WEIGHTS)

# The `cpu` preset (64 px crops, per-object outputs, key frames smoothed in the last 20 %), the run meant to replace
# the bundled weights: 16,000 steps in all. Its first 9,000 steps were trained in one sitting (`--preset cpu`, a
# 30,000-step schedule stopped there); their weights are committed (TRAIN64_START, without the optimiser state,
# under 10 MB). This target continues from them for 7,000 steps with a schedule of its own: lr 4e-3 (the first
# schedule's value at step 9,000), cosine to 0, the smoothness term from step 3,800 of 7,000 (12,800 of 16,000),
# seed 1 (new batches and crops), negatives from the fixed pool as then (negative_pool=20000). About 0.85 s per step
# on one core with the other core busy (100 min). Resumable.
TRAIN64_RUN := results/train/corr2distrib_synth_cpu64
TRAIN64_START := methods/corr2distrib/weights/synth-cpu64-step9000.pt
train-cpu64: data
	$(VENV)/bin/bopdist train --method corr2distrib --dataset synth --bop-path $(DATA_ROOT) --preset cpu \
		--param init=$(TRAIN64_START) --param steps=7000 --param lr=4e-3 --param frame_smooth_start=0.5429 \
		--param seed=1 --param negative_pool=20000 --out $(TRAIN64_RUN)_cont

# Real images: the `cpu` preset (64 px, per-object outputs) trained on synthetic renders of the T-LESS CAD models of
# scene 1 (objects 2, 25, 29, 30) and nothing else, evaluated with GT crops on the 50 real test images of ../shared
# under BOP-Distrib GT (candidate symmetries from the CAD models). `make eval-tless` scores the bundled weights
# (TLESS_WEIGHTS, a few minutes; where that file is missing it trains it first, so the run is end to end);
# `make train-tless` runs the last stage that made them (the first two, stopped mid-schedule, are given below with
# their parameters), and `make train-tless eval-tless` is the run from the committed stage-2 weights to the scores.
# Every step resumes or skips finished work; not with -j (the weights file's rule would start a second training).
# Stage 1, 5,750 steps (`--preset cpu --param negative_pool=20000 --out $(TLESS_RUN)`, its 30,000-step schedule
# stopped there, on the 5,000 renders below; 0.75 s per step on one core with the other busy), committed without the
# optimiser state (TLESS_START). Stage 2 continued from them with the first schedule's rest (lr 4.57e-3, its value at step 5,750,
# cosine to 0 over 24,250 steps, the smoothness term from step 24,000 of 30,000, seed 1) and was stopped after 9,000
# steps (14,750 in all; 0.4-0.67 s per step), committed without the optimiser state too (TLESS_MIDDLE). Both drew
# their InfoNCE negatives from a fixed pool of 20,000 points per object (negative_pool=20000, what the code did then;
# the `cpu` preset's default is now 0).
# Stage 3 continues from those with a shorter schedule of its own so that the run ends at 24,000 steps: lr 3.20e-3
# (stage 2's value where it stopped), cosine to 0 over 9,250 steps, the smoothness term on the key frames in the last
# 20 % of the 24,000 (from step 19,200: frame_smooth_start 0.4811 of the 9,250), seed 2 (new batches and crops), and
# fresh negatives at every step (negative_pool=0: the same stage with the fixed pool learnt the pool by heart and
# fell to P_MPD 0.048 on the real images, docs/corr2distrib.md). It installs its model.pt as the bundled weights.
# About 60 min on one core (the renders 11 min more where they are missing).
TLESS_OBJECTS := 2 25 29 30
TLESS_RUN := results/train/corr2distrib_tless-s1_cpu64
TLESS_START := methods/corr2distrib/weights/tless-s1-cpu64-step5750.pt
TLESS_MIDDLE := methods/corr2distrib/weights/tless-s1-cpu64-step14750.pt
TLESS_WEIGHTS ?= methods/corr2distrib/weights/tless-s1-cpu64.pt
train-tless: install
	$(VENV)/bin/bopdist synth --models $(BOP_PATH)/tless/models_cad --objects $(TLESS_OBJECTS) --name tless-s1 \
		--splits train_pbr --out $(DATA_ROOT)
	$(VENV)/bin/bopdist train --method corr2distrib --dataset tless-s1 --bop-path $(DATA_ROOT) --preset cpu \
		--param init=$(TLESS_MIDDLE) --param steps=9250 --param lr=3.20e-3 --param frame_smooth_start=0.4811 \
		--param seed=2 --param negative_pool=0 --out $(TLESS_RUN)_fresh --install $(TLESS_WEIGHTS)

# Only where the weights file is missing: a committed one is scored as it is (never retrained behind the user's back).
$(TLESS_WEIGHTS):
	$(MAKE) train-tless TLESS_WEIGHTS=$(TLESS_WEIGHTS)

eval-tless: install | $(TLESS_WEIGHTS)
	$(VENV)/bin/bopdist symmetries --dataset tless --bop-path $(BOP_PATH) --out results/tless-candidates --quiet
	$(VENV)/bin/bopdist annotate --dataset tless --bop-path $(BOP_PATH) --candidates results/tless-candidates \
		--out results/tless-distrib
	$(VENV)/bin/bopdist gt-info --dataset tless --split test --bop-path $(BOP_PATH) --out results/tless-gtinfo --quiet
	$(VENV)/bin/python bench/bench_corr2distrib.py --dataset tless --bop-path $(BOP_PATH) \
		--distrib-root results/tless-distrib --gt-info-root results/tless-gtinfo --param weights=$(TLESS_WEIGHTS) \
		--param models=$(BOP_PATH)/tless/models_cad --out results/corr2distrib-tless-real/$(subst /,_,$(basename $(TLESS_WEIGHTS)))

# How the BOP-Distrib GT of the real slice (|G_k| per object) and the ranking of its submissions move with
# eps_d, eps_n and tau, one at a time around the SPEC defaults: results/sensitivity/sensitivity.md (table and
# conclusion), gk_visibility.png, ranking.png. Candidates from the CAD models first; finished annotations are reused.
sensitivity: install
	$(VENV)/bin/bopdist symmetries --dataset tless --bop-path $(BOP_PATH) --out results/tless-candidates --quiet
	$(VENV)/bin/bopdist sensitivity --dataset tless --bop-path $(BOP_PATH) --candidates results/tless-candidates \
		--results $(RESULTS) --lenient --out results/sensitivity

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
