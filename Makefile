# Two entry points that work on a fresh machine with Python 3.11+ and make:
#   make demo   -- set up .venv, run the paper scenario
#   make test   -- set up .venv, run the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-vcan test-vcan-ci bench venv clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,plots]'
	if command -v npm >/dev/null; then npm ci --prefix tools/mcapjs --no-audit --no-fund --silent; fi
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/rtctl demo

# the whole native suite: what does not run on the wall clock two at a time (pytest-xdist: the
# lock-step pairs and CLI runs mostly wait on each other), then the real-time tests alone
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 -m "not realtime"
	$(BIN)/python -m pytest -q -m realtime

# the SocketCAN tier: a Debian kernel with vcan0 under QEMU (needs root for apt, see README); its
# files named, since importing every test module under emulation alone takes minutes
test-vcan: $(STAMP)
	tools/vcan_qemu.sh --timeout 1800 $(BIN)/python -m pytest -q -p no:cacheprovider -m vcan \
		tests/test_vcan_smoke.py tests/test_canutils_peers.py tests/test_hil.py tests/test_live.py

# CI's share of that tier: SocketCAN itself and can-utils against python-can on vcan0 (1 min of
# tests, 3.5 min with can-utils on a lock-step run's traffic too: beyond what the budget leaves). The whole tier is beyond CI's budget under QEMU's emulation: 23 min on 2026-12-16,
# 10 of them the cangen flood test, which stalls there (a random frame forges one of ours by
# chance over that long a run: issue 15) and 13 the rest.
VCAN_CI := tests/test_vcan_smoke.py
test-vcan-ci: $(STAMP)
	tools/vcan_qemu.sh --timeout 900 $(BIN)/python -m pytest -q -p no:cacheprovider -m vcan $(VCAN_CI)

bench: $(STAMP)
	$(BIN)/python tools/bench_core.py
	$(BIN)/python tools/bench_hil.py
	$(BIN)/python tools/bench_recorder.py
	$(BIN)/python tools/bench_transport.py
	$(BIN)/python tools/bench_lockstep_cpu.py

clean:
	rm -rf $(VENV) build *.egg-info
