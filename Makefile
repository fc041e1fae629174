# The two set-up commands of the README: `make experiment` (main job) and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
BUILD_STAMP := ros_ws/install/.built
ENV := . ros_ws/env.sh &&
CONFIG ?= ros_ws/config/default.yaml
# settings over the config, e.g. SET="ceps.optimizer=sep_cma experiment.name=paper_sep_cma"
SET ?=
PYTEST_ARGS ?=

.PHONY: setup build test bench experiment clean clean-numba

setup: $(STAMP) $(BUILD_STAMP)

$(STAMP): requirements.txt constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements.txt -c constraints.txt
	touch $@

$(BUILD_STAMP): $(STAMP) $(wildcard src/*/setup.py src/*/setup.cfg src/*/package.xml)
	$(ENV) cd ros_ws && colcon build --symlink-install --event-handlers console_cohesion- summary-
	$(ENV) python tools/warm_numba.py
	touch $@

build: $(STAMP)
	$(ENV) cd ros_ws && colcon build --symlink-install
	$(ENV) python tools/warm_numba.py
	touch $(BUILD_STAMP)

test: setup
	$(ENV) python -m pytest tests src $(PYTEST_ARGS)

bench: setup
	$(ENV) python tools/warm_numba.py && python -m bench.run

experiment: setup
	$(ENV) python -m ceps_node.experiment --config $(CONFIG) $(foreach s,$(SET),--set $(s))

# numba's on-disk cache tracks only each kernel's own file: after editing a module whose
# kernels others inline (e.g. arm_sim_node/plant.py), drop the cache.
clean-numba:
	find src ros_ws/build -name '*.nbi' -delete -o -name '*.nbc' -delete 2>/dev/null || true

clean: clean-numba
	rm -rf ros_ws/build ros_ws/install ros_ws/log
