# One command each: make install / make test / make demo / make bench
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-hardware demo bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# Two workers: the real-time tests (mock flights, links, viewer) one after another on one, the
# computing ones at the lowest priority on the other (tests/conftest.py BATCH_MODULES).
test: install
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

# Opt-in: real devices named by GS_CF_URI, GS_CAMERA, GS_MOCAP (GS_ALLOW_FLIGHT=1 for the hop);
# see tests/hardware/conftest.py. `make test` never collects tests/hardware (needs --hardware).
test-hardware: install
	$(BIN)/python -m pytest -v -ra --hardware tests/hardware

# The paper's first claim, in one minute: the same 10 m mission over a floor whose straight line
# is feature-poor, flown passively (goal velocity alone) and actively (the potential field);
# then a mock flight of arena_home (prints its log folder and the command that opens its recording).
DEMO_WORLD := configs/worlds/paper_plain_strip.yaml
DEMO_MISSION := configs/missions/paper_plain_strip.yaml
demo: install
	$(BIN)/groundstation sim --world $(DEMO_WORLD) --mission $(DEMO_MISSION) --state vo --passive --out logs/demo/passive
	$(BIN)/groundstation sim --world $(DEMO_WORLD) --mission $(DEMO_MISSION) --state vo --out logs/demo/active --rrd logs/demo/active/flight.rrd
	$(BIN)/groundstation bench
	@echo "pictures: logs/demo/passive/report.png logs/demo/active/report.png; recording: logs/demo/active/flight.rrd"
	@echo "a mock flight in real time: the real cflib over UDP to the simulated Crazyflie, arena_home's waypoints"
	$(BIN)/groundstation fly --sim --world configs/worlds/arena_home.yaml --mission configs/missions/arena_home.yaml --viewer none --log-dir logs/demo/flights

bench: install
	$(BIN)/groundstation bench --json

clean:
	rm -rf $(VENV) build *.egg-info
