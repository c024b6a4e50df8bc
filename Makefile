# Two commands set everything up on a fresh machine with Python 3.11:
#   make demo   creates .venv, installs, runs `hil run` on the default scenario
#   make test   creates .venv, installs, runs ruff, the import-linter layer contracts and the tests
#   make test-loaded   the same suite beside a CPU hog that keeps one core busy
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-loaded lint venv clean

demo: $(STAMP)
	$(BIN)/hil run

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/pytest -n auto

# The hog is a Python busy loop in the background (one core); the EXIT trap kills it however
# pytest ends (pass, fail, Ctrl-C), so no process is left behind.
test-loaded: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -c 'while True: pass' & hog=$$!; \
	trap 'kill $$hog 2>/dev/null' EXIT; trap 'exit 130' INT TERM; \
	echo "CPU hog running (pid $$hog)"; \
	$(BIN)/pytest -n auto

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
