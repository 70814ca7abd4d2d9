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

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(TEST_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@ $(STAMP)

demo: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/amr-tool demo-log -o $(OUT)/writer_demo.mcap
	$(BIN)/amr-tool info $(OUT)/writer_demo.mcap

lint: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q
	@mkdir -p out
	$(BIN)/amr-tool check datasets/reference --junit out/reference-junit.xml

# Re-simulate the reference logs from datasets/reference/manifest.toml, show what changed in
# their decoded content and analysis results, and replace them (docs/CHECKS.md).
reference: $(TEST_STAMP)
	$(BIN)/python -m amr_tool.cli.reference regenerate

clean:
	rm -rf $(VENV) out .pytest_cache
