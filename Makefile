# The front door of g3t_ros.  `make demo` runs the main job, `make test` the linter and the whole suite.
# Both create .venv/ at the repository root when it is missing or out of date.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Keep DDS on loopback for everything started from here (tests, demo, benchmarks).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
# CPU profile of the test run (test/cpu_profile.py): native, or lower (every numeric library one
# instruction-set level below this CPU, one thread).  .ci/run runs both.
CPU_PROFILE ?= native

.PHONY: venv test demo bench clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -qq --upgrade pip
	$(PY) -m pip install -qq -r requirements.txt
	$(PY) -m pip install -qq --no-deps --no-build-isolation -e .
	touch $(STAMP)

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) test/cpu_profile.py describe $(CPU_PROFILE)
	env $$($(PY) test/cpu_profile.py env $(CPU_PROFILE)) $(PY) -m pytest test; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing"; exit 1; fi; exit $$rc

demo: $(STAMP)
	$(VENV)/bin/g3t demo --out demo_out

bench: $(STAMP)
	for b in align bag backend graph grid map model places replay synth view; do $(VENV)/bin/g3t bench $$b --json || exit 1; done

clean:
	rm -rf $(VENV) build install log demo_out
