# The two commands of the README: `make case-study` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PACKAGES := coop_model coop_ros coop_sim coop_ik coop_control coop_bag coop_bringup coop_foxglove
PACKAGE_FILES := $(foreach p,$(PACKAGES),ros2_ws/src/$(p)/setup.py ros2_ws/src/$(p)/package.xml)
STAMP := $(VENV)/.setup-done
# test processes of `make test` (pytest-xdist; whole files per process); the tests marked
# `alone` (timing under load) run after them, one at a time
TEST_WORKERS ?= 2

.PHONY: setup case-study test bench clean

setup: $(STAMP)

# Idempotent: rebuilt only when the pins or the package manifests change.
$(STAMP): requirements.txt requirements-dev.txt $(PACKAGE_FILES)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q --upgrade pip
	$(PY) -m pip install --disable-pip-version-check -q -r requirements-dev.txt
	$(PY) -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation \
		$(foreach p,$(PACKAGES),-e ros2_ws/src/$(p))
	touch $@

case-study: setup
	$(VENV)/bin/case_study all --bags bags --force

test: setup
	status=0; \
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile -m "not alone" || status=$$?; \
	$(PY) -m pytest -m alone || status=$$?; \
	exit $$status

bench: setup
	$(PY) bench/run.py

clean:
	rm -rf $(VENV) build install log
