# airvla_synth: `make synth SCENE=gate_left` and `make test` do all set-up themselves.
SHELL := /bin/bash
# SCENE: a config under configs/ (gate_left, ci_tiny, ...), or a scene under scenes/ with no config of its own
# (one `airvla-synth scene init` wrote), run with the defaults.
SCENE ?= gate_left
VENV ?= .venv
ARGS ?=
# SCENES: the scenes `make train-set` runs and merges into one training set (outputs/train_set/dataset).
SCENES ?= gate_left,gate_right
# A Python >= 3.12: $(PYTHON) if given, else python3.13/python3.12 on PATH, else pyenv's 3.12.
PYTHON ?= $(shell for p in python3.13 python3.12; do command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; assert sys.version_info >= (3, 12)' 2>/dev/null && { echo $$p; exit; }; done; \
	for v in $$(pyenv versions --bare 2>/dev/null | grep -E '^3\.1[2-9]' | sort -V); do echo "$$(pyenv root)/versions/$$v/bin/python3"; exit; done; echo python3)
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install synth train-set test test-all bench bench-closed-loop lint clean

install: $(STAMP)

$(STAMP): pyproject.toml plugins/lerobot_env_airvla/pyproject.toml plugins/lerobot_policy_airflow/pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else "airvla_synth needs Python >= 3.12 (lerobot 0.6); pass PYTHON=/path/to/python3.12")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,ray]'
	$(PY) -m pip install --quiet --no-deps -e plugins/lerobot_env_airvla
	$(PY) -m pip install --quiet --no-deps -e plugins/lerobot_policy_airflow
	@touch $(STAMP)

synth: $(STAMP)
	$(VENV)/bin/airvla-synth run --config $(SCENE) $(ARGS)

train-set: $(STAMP)
	$(VENV)/bin/airvla-synth train-set --scenes $(SCENES) $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q $(ARGS)

test-all: $(STAMP)
	$(PY) -m pytest -q -m '' $(ARGS)

# Every CPU bench, one after another; a failing one is reported at the end and does not stop the others.
# bench/gpu_check.py exits 2 without CUDA: reported as skipped (with its reason, printed by it).
# Not here: the helper modules (render_baseline_kernel.py, timing.py) and the hours-long closed-loop
# experiment (`make bench-closed-loop`), bench/payload_guidance.py (it flies a trained checkpoint: --policy) and
# bench/runtime_modes.py (evaluations of a policy, --policy), bench/generalization.py (two trainings, half an hour).
BENCH_NOT_RUN := bench/render_baseline_kernel.py bench/timing.py bench/closed_loop.py bench/payload_guidance.py \
	bench/runtime_modes.py bench/generalization.py
bench: $(STAMP)
	@failed=; for b in $(filter-out $(BENCH_NOT_RUN),$(sort $(wildcard bench/*.py))); do echo "== $$b"; \
	  $(PY) $$b; rc=$$?; \
	  if [ "$$b" = bench/gpu_check.py ] && [ $$rc -eq 2 ]; then echo "== $$b: skipped (no CUDA here, see above)"; \
	  elif [ $$rc -ne 0 ]; then echo "== $$b: FAILED (exit $$rc)"; failed="$$failed $$b"; fi; done; \
	  if [ -n "$$failed" ]; then echo "make bench: failed:$$failed"; exit 1; fi; echo "make bench: every CPU bench ran"

bench-closed-loop: $(STAMP)
	$(PY) bench/closed_loop.py $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check airvla_synth tests bench plugins

clean:
	rm -rf outputs .pytest_cache
