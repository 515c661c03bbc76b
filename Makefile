# The two commands of the README. Both create .venv if it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test regen paper-claims mujoco soak tune-study bench clean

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
	$(PY) -m harness.studies.claims

# docs/soak.md and docs/img/soak.png: an hour of the compiled panda-plane controller with sensor
# noise on the compiled plant (about 20 minutes on one core).
soak: $(STAMP)
	$(PY) -m harness.studies.soak

# docs/tune.md: `ahc tune` against gains by hand on three specs (a few minutes).
tune-study: $(STAMP)
	$(PY) -m harness.studies.tuning

# docs/mujoco.md and docs/img/mujoco-*.png: the controllers on MuJoCo's contact (a few minutes).
mujoco: $(STAMP)
	$(PY) -m harness.studies.mujoco

# About 25 minutes on 2 cores (the Pinocchio C++ peer needs the bench extra's headers).
bench: $(STAMP)
	$(PY) -m pip install -q -e '.[test,bench]'
	$(VENV)/bin/ahc bench --json docs/benchmarks.json --plot docs/img/benchmarks.png \
	    --markdown docs/benchmarks.md

clean:
	rm -rf build *.egg-info .pytest_cache
