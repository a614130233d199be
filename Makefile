# Entry points for a fresh clone with only Python 3 installed:
#   make demo   — create .venv, install, run the main job
#   make test   — create .venv, install with dev extras, lint, type-check, build the docs, run the test suite
#   make docs   — build the HTML API reference into docs/_build/html (warnings are errors)
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: demo test lint docs clean clean-jit

$(BIN)/activate: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(BIN)/activate

demo: $(BIN)/activate
	$(BIN)/safe-manip run problems/triangle_goal_a.toml problems/triangle_goal_b.toml --out out

lint: $(BIN)/activate
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# -E: read every page afresh, so that -W also fails on warnings of pages that did not change.
docs: $(BIN)/activate
	$(BIN)/sphinx-build -W --keep-going -E -b html docs docs/_build/html

test: lint docs
	$(BIN)/python -m pytest

clean: clean-jit
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache docs/_build

# numba's disk cache is keyed by each kernel's own file: a kernel calling one from another file
# keeps the old code after that file changes.
clean-jit:
	find safe_manip -name '*.nbi' -delete -o -name '*.nbc' -delete
