# Two commands: `make demo` (set up, run the chain, write a report) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint system

demo: $(STAMP)
	$(BIN)/ribpath demo -o demo-out --force

# one test file per worker, one numeric thread each: two workers on two cores beat one worker
# with two threads (torch's threads fight when oversubscribed)
test: $(STAMP)
	$(BIN)/ruff check .
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
	  $(BIN)/python -m pytest -q -n auto --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/lint-imports

# open3d needs libusb-1.0 at import time, and the report's browser test Debian's chromium;
# install them when missing (needs root and apt).
system:
	@missing=""; \
	ldconfig -p | grep -q libusb-1.0.so.0 || missing="$$missing libusb-1.0-0"; \
	command -v chromium >/dev/null || missing="$$missing chromium"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get install -y -q $$missing || (apt-get update -q && apt-get install -y -q $$missing); \
	  else echo "ribpath needs:$$missing: run 'sudo apt-get install$$missing'"; exit 1; fi; \
	fi

$(STAMP): pyproject.toml | system
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)
