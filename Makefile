# The two commands of the README, and the steps they need. Make is used (rather than a shell
# script) because it redoes only what is out of date: the venv is rebuilt only when the lock
# file changes, and `make demo` / `make test` on a fresh clone create everything from nothing.
#
#   make demo   planner + hardware bridge (mock CAN) follow the paper's S-bend, with plots
#   make test   colcon build + colcon test, pytest's own summary, non-zero on any failure
#   make test-noble   the same on Ubuntu 24.04's numpy, PyYAML, matplotlib and python-can
#
# Extra arguments: make demo DEMO_ARGS="--scenario helix --speedup 4"

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-$(shell cat requirements/lock.txt | md5sum | cut -c1-12)
DEMO_ARGS ?=
# colcon's own work folders; COLCON_IGNORE keeps colcon from crawling the venv.
COLCON := source $(VENV)/bin/activate && colcon
COLCON_ARGS := --base-paths . --build-base build --install-base install

# The same suite on the versions Ubuntu 24.04 (a Jazzy robot) ships for numpy, PyYAML,
# matplotlib and python-can (requirements/noble.txt), in a venv and colcon spaces of its own.
NOBLE_VENV := .venv-noble
NOBLE_STAMP := $(NOBLE_VENV)/.installed-$(shell cat requirements/lock.txt requirements/top-level.in requirements/noble.txt | md5sum | cut -c1-12)
NOBLE_COLCON := source $(NOBLE_VENV)/bin/activate && colcon --log-base log-noble
NOBLE_ARGS := --base-paths . --build-base build-noble --install-base install-noble

.PHONY: demo test build venv bench reproduce soak lock clean test-noble build-noble

venv: $(STAMP)

$(STAMP): requirements/lock.txt
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --disable-pip-version-check -r requirements/top-level.in -c requirements/lock.txt
	$(VENV)/bin/python -m pip check
	touch $(VENV)/COLCON_IGNORE
	touch $@

build: $(STAMP)
	$(COLCON) build $(COLCON_ARGS) --event-handlers console_cohesion+

test: build
	rm -rf build/snake_path_follower/pytest_results
	$(COLCON) test $(COLCON_ARGS) --event-handlers console_direct+ \
		--pytest-args -p no:cacheprovider -o console_output_style=classic; \
	status=$$?; \
	$(COLCON) test-result --test-result-base build --verbose && exit $$status

$(NOBLE_STAMP): requirements/lock.txt requirements/top-level.in requirements/noble.txt
	rm -rf $(NOBLE_VENV)
	$(PYTHON) -m venv $(NOBLE_VENV)
	$(PYTHON) requirements/with_pins.py requirements/noble.txt requirements/lock.txt > $(NOBLE_VENV)/lock.txt
	$(PYTHON) requirements/with_pins.py requirements/noble.txt requirements/top-level.in > $(NOBLE_VENV)/top-level.in
	$(NOBLE_VENV)/bin/python -m pip install --quiet --disable-pip-version-check -r $(NOBLE_VENV)/top-level.in -c $(NOBLE_VENV)/lock.txt
	$(NOBLE_VENV)/bin/python -m pip check
	touch $(NOBLE_VENV)/COLCON_IGNORE
	touch $@

build-noble: $(NOBLE_STAMP)
	$(NOBLE_COLCON) build $(NOBLE_ARGS) --event-handlers console_cohesion+

test-noble: build-noble
	rm -rf build-noble/snake_path_follower/pytest_results
	$(NOBLE_COLCON) test $(NOBLE_ARGS) --event-handlers console_direct+ \
		--pytest-args -p no:cacheprovider -o console_output_style=classic; \
	status=$$?; \
	$(NOBLE_COLCON) test-result --test-result-base build-noble --verbose && exit $$status

demo: build
	source install/setup.bash && install/snake_path_follower/lib/snake_path_follower/demo $(DEMO_ARGS)

reproduce: build
	source install/setup.bash && install/snake_path_follower/lib/snake_path_follower/reproduce

bench: build
	source install/setup.bash && install/snake_path_follower/lib/snake_path_follower/bench $(BENCH_ARGS)

# The bridge in mock mode for SOAK_ARGS (default 10 minutes): paths back and forth, random
# faults, enable/disable, quick stops; every CAN target judged (test/soak.py). Not in `make test`.
SOAK_ARGS ?= --minutes 10
soak: build
	source install/setup.bash && source $(VENV)/bin/activate && cd test && \
		python soak.py --output ../soak_output $(SOAK_ARGS)

# Re-resolve the pinned set from requirements/top-level.in (needs network access to PyPI).
lock:
	rm -rf /tmp/spf-lock && $(PYTHON) -m venv /tmp/spf-lock
	/tmp/spf-lock/bin/pip install --quiet -r requirements/top-level.in
	/tmp/spf-lock/bin/pip freeze --all | grep -v '^pip==' > requirements/lock.txt

clean:
	rm -rf build install log $(VENV) build-noble install-noble log-noble $(NOBLE_VENV)
