# The front door. `make demo` and `make test` each do the whole set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEVSTAMP := $(VENV)/.installed-dev

.PHONY: demo test lint bench fuzz acceptance acceptance-campaign clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $(STAMP)

$(DEVSTAMP): $(STAMP) pyproject.toml
	# The ray extra too, so the campaign's Ray test runs in `make test` (~20 s, ~240 MB).
	$(PY) -m pip install -q -e '.[dev,ray]'
	# MAVProxy's full dependency set is ~1 GB (vtk, opencv, wxPython); its console needs only
	# pymavlink, pyserial and pexpect, installed above.
	$(PY) -m pip install -q --no-deps mavproxy==1.8.75
	# Stable-Baselines3 for its tests (the gymnasium face, the SB3 comparison): its own
	# dependencies (torch, gymnasium, numpy, cloudpickle) are already pinned above.
	$(PY) -m pip install -q --no-deps stable-baselines3==2.9.2
	touch $(DEVSTAMP)

demo: $(STAMP)
	$(VENV)/bin/canopy fly

test: lint
	$(PY) -m pytest -q

lint: $(DEVSTAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy protocol sim_bridge onboard ground_station training canopy

bench: $(STAMP)
	$(VENV)/bin/canopy bench sim
	$(VENV)/bin/canopy bench

# Fuzz the running stack while it hovers: 10^5 frames at the UDP gateway (random bytes,
# truncated and bit-flipped frames, every common.xml message with random fields and targets)
# and invalid payloads on every Zenoh key it subscribes to; with signing on (every frame
# refused, hover error < 5 cm), then without (no process dies, every acceptance logged, every
# rejection counted). `make test` runs a 10^4 version. Results in runs/fuzz-*/fuzz.json.
fuzz: $(DEVSTAMP)
	$(PY) -m canopy.fuzz --frames 100000 --out runs/fuzz-signed
	$(PY) -m canopy.fuzz --frames 100000 --no-signing --out runs/fuzz-unsigned

# Long runs (not CI): the scenario benchmark over 3 seeds and three flight conditions (90
# flights), and the flying policy's (paper_track's) evaluation under paper and mismatch. The
# README reports their results with the date and revision.
ACCEPT := runs/acceptance
acceptance: $(STAMP)
	$(VENV)/bin/canopy bench --seeds 3 --conditions paper,breeze,mismatch --out $(ACCEPT)/bench
	$(VENV)/bin/canopy eval --policy paper_track --episodes 200 --seed 3 \
		--conditions paper --starts perturbed \
		--out $(ACCEPT)/eval-paper
	$(VENV)/bin/canopy eval --policy paper_track --episodes 200 --seed 3 \
		--conditions mismatch --starts perturbed \
		--out $(ACCEPT)/eval-mismatch
	# the other corner of the mismatch (the preset is mass +3 % / kf -3 %; this is -3 % / +3 %)
	$(VENV)/bin/canopy eval --policy paper_track --episodes 200 --seed 3 --starts perturbed \
		--conditions tests/training/conditions/mismatch_light.toml --out $(ACCEPT)/eval-mismatch-light
	$(VENV)/bin/canopy eval --task track --policy paper_track --seed 0 --conditions paper \
		--out $(ACCEPT)/eval-track-paper
	$(VENV)/bin/canopy eval --task track --policy paper_track --seed 0 --conditions mismatch \
		--out $(ACCEPT)/eval-track-mismatch
	$(MAKE) acceptance-campaign

# Issue 15's campaign acceptance: 2 scenarios x 2 conditions x 3 seeds on the local pool, then
# on a local Ray instance (installs the ray extra), then the per-run results compared.
acceptance-campaign: $(STAMP)
	$(PY) -m pip install -q -e '.[ray]'
	$(VENV)/bin/canopy campaign benchmarks/campaign/acceptance.toml --out $(ACCEPT)/campaign-pool
	$(VENV)/bin/canopy campaign benchmarks/campaign/acceptance.toml --ray local \
		--out $(ACCEPT)/campaign-ray
	$(PY) -m canopy.campaign compare $(ACCEPT)/campaign-pool $(ACCEPT)/campaign-ray

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .mypy_cache
