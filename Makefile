# The front door. `make demo` and `make test` each do the whole set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEVSTAMP := $(VENV)/.installed-dev

.PHONY: demo test lint bench acceptance clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $(STAMP)

$(DEVSTAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install -q -e '.[dev]'
	# MAVProxy's full dependency set is ~1 GB (vtk, opencv, wxPython); its console needs only
	# pymavlink, pyserial and pexpect, installed above.
	$(PY) -m pip install -q --no-deps mavproxy==1.8.75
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

# Long runs (not CI): the scenario benchmark over 3 seeds and three flight conditions (90
# flights), and the shipped policy's evaluation under paper and mismatch. The README reports
# their results with the date and revision.
ACCEPT := runs/acceptance
acceptance: $(STAMP)
	$(VENV)/bin/canopy bench --seeds 3 --conditions paper,breeze,mismatch --out $(ACCEPT)/bench
	$(VENV)/bin/canopy eval --episodes 200 --seed 3 --conditions paper --starts perturbed \
		--out $(ACCEPT)/eval-paper
	$(VENV)/bin/canopy eval --episodes 200 --seed 3 --conditions mismatch --starts perturbed \
		--out $(ACCEPT)/eval-mismatch

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .mypy_cache
