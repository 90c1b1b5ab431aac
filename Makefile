# bulletform: every target installs into .venv first if needed.
PY      := .venv/bin/python
THREADS ?= 2
EXTRAS  ?= dev,pettingzoo
comma   := ,
# one stamp per set of extras, so `make install EXTRAS=...` installs what it is asked for
STAMP   := .venv/.installed-$(subst $(comma),-,$(EXTRAS))

.PHONY: install test test-fast lint train eval bench clean

install: $(STAMP)

$(STAMP): pyproject.toml constraints-cpu.txt
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints-cpu.txt -e ".[$(EXTRAS)]"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider tests

# the unit tests: no simulator episode longer than a few seconds, no training, pools or Ray
test-fast: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider -m "not slow" tests

lint: $(STAMP)
	$(PY) -m ruff check bulletform tests bench experiments
	$(PY) -m ruff format --check bulletform tests bench experiments

train: $(STAMP)
	$(PY) -m bulletform.train --config train/paper.toml --run-dir runs/paper-triangulation --resume-if-exists

eval: $(STAMP)
	$(PY) -m bulletform.evaluate --config evaluate/default.toml --out reports/default

bench: $(STAMP)
	$(PY) -m bulletform.bench --out bench/results.json

clean:
	rm -rf .venv build *.egg-info
