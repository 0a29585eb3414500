# knotlab: every target that needs Python first makes sure .venv is there and current.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.knotlab-installed

.PHONY: setup browser test demo lint bench model clean help

help:
	@echo "make setup  - create .venv and install knotlab with its dev extras (quick when nothing changed)"
	@echo "make test   - the whole test suite (real zenoh, real pybullet)"
	@echo "make demo   - the main job on the local stack"
	@echo "make lint   - ruff"
	@echo "make bench  - benchmarks, results in bench/results/ and docs/benchmarks.md"
	@echo "make model  - collect the expert's demonstrations and train the default CAE-LSTM (models/default)"

$(BIN)/python:
	$(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# reinstall only when the dependency list changed
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# the dashboard test drives a real browser: Debian's chromium, installed once when missing
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	  { echo "installing chromium for the dashboard test (apt-get)"; \
	    $$( [ "$$(id -u)" = 0 ] || echo sudo ) apt-get install -y -qq chromium >/dev/null 2>&1 || \
	    { $$( [ "$$(id -u)" = 0 ] || echo sudo ) apt-get update -qq >/dev/null 2>&1 && \
	      $$( [ "$$(id -u)" = 0 ] || echo sudo ) apt-get install -y -qq chromium >/dev/null; }; }

# two pytest-xdist workers, one test file each at a time (the files share module-scoped worlds and
# stacks): about half the one-process time. Session 7 went back to one process when the Foxglove
# live-view test failed under load; session 9 found why (foxglove-sdk refuses a subscription that
# comes before it has recorded the channel it advertised: docs/recorder.md) and the test now
# subscribes again
test: setup browser
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

demo: setup
	$(BIN)/knotlab demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: setup
	$(BIN)/python bench/run_all.py

# The shipped default CAE-LSTM (docs/learning.md, "The shipped default"): the small config trained
# on every condition, red-blue rope only. First the paper's experiment 1 (15 successful overhand
# pattern-1 and 15 bowknot demonstrations) trains models/exp1, whose CAE the default takes as it is
# (--cae-from: the CAE is most of the training time); then 15 demonstrations each of overhand
# patterns 2 and 3, 30 more bowknot demonstrations (the learned bowknot's grasp needs the tail's
# spread: docs/results.md, session 16) and 15 bowknot recovery demonstrations (the first grasp
# missed on purpose, --miss-m) join experiment 1's, and the default's LSTM learns them all. collect keeps successful
# runs only and stops with an error when too few succeed; an existing folder is appended to.
DEMOS := data/demos
model: setup
	$(BIN)/knotlab collect --policy expert --knot overhand --pattern 1 --trials 15 --seed 20000 --workers 2 --out $(DEMOS)/exp1
	$(BIN)/knotlab collect --policy expert --knot bowknot --trials 15 --seed 21000 --workers 2 --out $(DEMOS)/exp1
	$(BIN)/knotlab train --data $(DEMOS)/exp1 --config small --out models/exp1
	$(BIN)/knotlab collect --policy expert --knot overhand --pattern 2 --trials 15 --seed 22000 --workers 2 --out $(DEMOS)/all
	$(BIN)/knotlab collect --policy expert --knot overhand --pattern 3 --trials 15 --seed 23000 --workers 2 --out $(DEMOS)/all
	$(BIN)/knotlab collect --policy expert --knot bowknot --trials 30 --seed 21200 --workers 2 --out $(DEMOS)/all
	$(BIN)/knotlab collect --policy expert --knot bowknot --miss-m 0.05 --trials 15 --seed 21100 --workers 2 --out $(DEMOS)/all
	cp -n $(DEMOS)/exp1/*.mcap $(DEMOS)/all/
	$(BIN)/knotlab train --data $(DEMOS)/all --config small --cae-from models/exp1 --out models/default

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
