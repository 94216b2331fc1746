# slam-movable: two commands for a newcomer, `make demo` and `make test`.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
TORCH   := torch==2.13.0

.PHONY: setup test demo lint typecheck clean

setup: $(STAMP)

# Re-run the install only when the project's dependency list changes: a second `make setup` is quick.
$(STAMP): pyproject.toml
	@bash tools/ensure_libusb.sh
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first, pinned: this machine's CPU wheel. An unpinned torch pulls a multi-GB CUDA build.
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

test: setup
	$(BIN)/ruff check .
	$(BIN)/mypy slam_movable/
	$(BIN)/python -m pytest

demo: setup
	$(BIN)/slam-movable demo

lint: setup
	$(BIN)/ruff check .

typecheck: setup
	$(BIN)/mypy slam_movable/

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .mypy_cache
