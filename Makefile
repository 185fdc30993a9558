# Two entry points that work on a fresh machine with Python 3.11+ and make:
#   make demo   -- set up .venv, run the paper scenario
#   make test   -- set up .venv, run the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-vcan bench venv clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,plots]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/rtctl demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

# the SocketCAN tier: a Debian kernel with vcan0 under QEMU (needs root for apt, see README)
test-vcan: $(STAMP)
	tools/vcan_qemu.sh --timeout 1200 $(BIN)/python -m pytest -q -p no:cacheprovider -m vcan tests/

bench: $(STAMP)
	$(BIN)/python tools/bench_core.py
	$(BIN)/python tools/bench_hil.py
	$(BIN)/python tools/bench_recorder.py
	$(BIN)/python tools/bench_transport.py
	$(BIN)/python tools/bench_lockstep_cpu.py

clean:
	rm -rf $(VENV) build *.egg-info
