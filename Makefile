# The two commands of the README. Both create .venv if it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test regen paper-claims bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ahc demo

test: $(STAMP)
	$(PY) -m pytest -q -n 2

# Accept an intended change of the committed generated/ code.
regen: $(STAMP)
	$(VENV)/bin/ahc regen

paper-claims: $(STAMP)
	$(PY) docs/paper_claims.py

bench: $(STAMP)
	$(VENV)/bin/ahc bench --json docs/benchmarks.json --plot docs/benchmarks.png

clean:
	rm -rf build *.egg-info .pytest_cache
