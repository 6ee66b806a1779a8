# ecogsteer: `make demo` and `make test` work on a fresh machine with Python 3.11 and make.
PYTHON ?= python3.11
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: demo test bench install clean browser

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "make: $(PYTHON) not found (set PYTHON=/path/to/python3.11)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

install: $(STAMP)

## demo: simulate ECoG-like data from the paper's HUP64 models, estimate, steer, verify; report + .rrd in out/
demo: $(STAMP)
	$(VENV)/bin/ecogsteer run pipelines/demo.toml --out out/demo --rerun save

## test: the whole test suite
test: $(STAMP)
	$(PY) -m pytest -q

## bench: performance benchmarks against baselines measured in the same run
bench: $(STAMP)
	$(PY) benchmarks/run_all.py

## browser: headless Chromium for the report tests (Debian package)
browser:
	@command -v chromium >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq chromium; }

clean:
	rm -rf $(VENV) out .pytest_cache
