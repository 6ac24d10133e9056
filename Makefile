# Two commands set up everything on a fresh machine: `make train` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Where torch comes from: empty takes the package index's default build (the CPU one on this project's
# machines). For a GPU, set it to the wheel index of the CUDA build you want (README, "GPU"): the same torch
# version, pinned by the lock, from there.
TORCH_INDEX ?=

.PHONY: train test test-fast bench lint clean keras-venv reference-runs

$(STAMP): requirements.lock
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	# torch first, at the lock's pin (the CPU build here): installed with the rest, a resolver may pull another build.
	$(BIN)/python -m pip install --quiet "$$(grep '^torch==' requirements.lock)" $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(BIN)/python -m pip install --quiet -r requirements.lock
	touch $(STAMP)

# The paper recipe (Table I); extra Hydra overrides via ARGS="...".
train: $(STAMP)
	$(BIN)/python train.py experiment=paper $(ARGS)

# The whole suite on two worker processes (on 2 cores faster than one: most of its time is single-threaded
# processes starting); TEST_WORKERS=0 runs it in one.
# loadgroup: the tests that share one fixed-seed run (xdist_group) go to one worker.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup $(ARGS)

# The quick loop: the unit-level tests, everything not marked slow (about a minute), on the same workers.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup -m "not slow" $(ARGS)

# Every run the README and docs/results.md name, into mlruns/ (hours); then `python figures.py --all`.
reference-runs: $(STAMP)
	$(BIN)/python scripts/reference_runs.py $(ARGS)

bench: $(STAMP)
	$(BIN)/python -m bench $(ARGS)

# The paper's stack (Keras 3 on TensorFlow) in its own virtualenv, for `python -m bench --only keras`.
keras-venv: .venv-keras/.installed
.venv-keras/.installed:
	$(PY) -m venv .venv-keras
	.venv-keras/bin/python -m pip install --quiet tensorflow-cpu==2.21.0
	touch $@

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/lint-imports

clean:
	rm -rf $(VENV) .venv-keras .cache outputs multirun
