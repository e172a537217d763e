# Two commands: `make demo` (set up, run the chain, write a report) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint system

demo: $(STAMP)
	$(BIN)/ribpath demo -o demo-out --force

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/lint-imports

# open3d needs libusb-1.0 at import time; install it when missing (needs root and apt).
system:
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get install -y -q libusb-1.0-0 || (apt-get update -q && apt-get install -y -q libusb-1.0-0); \
	  else echo "open3d needs libusb-1.0-0: run 'sudo apt-get install libusb-1.0-0'"; exit 1; fi; \
	fi

$(STAMP): pyproject.toml | system
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)
