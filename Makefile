# Two commands for a fresh machine: `make demo` and `make test` (each creates .venv when missing).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.gmmkvs-installed
EXTRAS ?= ros,test,bench,colcon,interfaces

# DDS stays on loopback for every process started from here (tests, demo, benchmarks).
# `make demo` runs in DEMO_DOMAIN_ID; the tests never use it (test/conftest.py replaces it
# with a free id of their own), so a demo and a test run on one machine never meet.
DEMO_DOMAIN_ID ?= 37
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(DEMO_DOMAIN_ID)
export MPLBACKEND := Agg
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: venv demo test test-random bench mutation clean

$(STAMP): setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip "setuptools<80" wheel
	$(BIN)/python -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $@

venv: $(STAMP)

# The generator executes through FollowJointTrajectory: control_msgs is not on PyPI, so the
# test-only interface is built (once, cached in .cache/) and put on the paths first.
demo: $(STAMP)
	exports="$$($(BIN)/python test/build_interfaces.py)" && eval "$$exports" && \
	$(BIN)/gmmkvs demo --out demo_output

# Random order (pytest-randomly, a test extra): every test sets up what it needs, so no
# order may matter. `make test` shuffles with a fixed seed (TEST_SEED) so that CI and a
# developer see the same order; `make test SEED=N` replays another order and
# `make test-random` draws a fresh seed (printed first; SEED=N replays it).
TEST_SEED := 20261216
test: $(STAMP)
	$(BIN)/ruff check gmmkvs_ros test bench docs launch setup.py
	@seed="$(or $(SEED),$(TEST_SEED))"; \
	echo "test order: pytest-randomly seed $$seed (make test SEED=$$seed replays it)"; \
	$(BIN)/python -m pytest -q -p no:cacheprovider -p randomly --randomly-seed=$$seed test

test-random: $(STAMP)
	$(MAKE) test SEED=$(or $(SEED),$$(od -An -N4 -tu4 /dev/urandom | tr -d ' '))

bench: $(STAMP)
	$(BIN)/python bench/run_all.py --out bench/results.json

# Mutation testing of the gate, the stop braking function, the bag writer and recovery, the
# model loader, select_k and the EM kernels (mutmut, setup.cfg [mutmut]); not in CI: it takes long.
# Prints the kill rate per module (target >= 90 %) and the surviving mutants.
mutation: $(STAMP)
	$(BIN)/python -c "import mutmut" 2>/dev/null || $(BIN)/python -m pip install --quiet -e ".[mutation]"
	$(BIN)/python test/mutation.py

clean:
	rm -rf $(VENV) build install log demo_output .pytest_cache mutants
