# Two set-up commands for a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
OUT ?= out/demo

.PHONY: demo test lint clean reference

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# -qq: pip prints errors only. setuptools' editable install always prints an information notice
# about its import hook (not a problem of this project); -qq keeps the set-up output to errors.
# precompile: numba compiles analyze's and simulate's kernels once here (about 40 s) instead of
# in the first analyze or simulate (docs/PERFORMANCE.md, "First run").
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -qq -e .
	$(BIN)/amr-tool precompile
	touch $@

$(TEST_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -qq -e ".[test]"
	$(BIN)/amr-tool precompile
	touch $@ $(STAMP)

# The main job end to end: simulate the thesis robot with 20 kg off-centre on the tray, look
# at the log, analyse it, and leave a rerun recording to open.
demo: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/amr-tool simulate --scenario circle --duration 20 --payload-kg 20 --payload-at 0.4,0.2 \
		--seed 1 --overwrite -o $(OUT)/circle_payload.mcap
	$(BIN)/amr-tool info $(OUT)/circle_payload.mcap
	$(BIN)/amr-tool analyze $(OUT)/circle_payload.mcap -o $(OUT)/analysis --rrd $(OUT)/circle_payload.rrd
	@echo "Open the recording: $(BIN)/amr-tool view $(OUT)/circle_payload.rrd  (add --web for a browser)"

lint: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy

test: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -q
	@mkdir -p out
	$(BIN)/amr-tool check datasets/reference --junit out/reference-junit.xml

# Re-simulate the reference logs from datasets/reference/manifest.toml, show what changed in
# their decoded content and analysis results, and replace them (docs/CHECKS.md).
reference: $(TEST_STAMP)
	$(BIN)/python -m amr_tool.cli.reference regenerate

clean:
	rm -rf $(VENV) out .pytest_cache
