# Quick start: `make demo` (set up, then run the main job on the embedded clip)
# and `make test` (set up, then run the test suite).
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.stream-cari-installed
TEST_STAMP := $(VENV)/.stream-cari-test-installed
DEMO_INPUT ?= recordings/astronaut.mp4

.PHONY: setup demo test bench recordings clean

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) bash scripts/setup.sh
	touch $@

# The tests also need the headless browser for the live panel's end-to-end test, the
# benchmarks' independent judge (dlib) for the round-trip tests, and Ray for batch's Ray tests.
$(TEST_STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) bash scripts/setup.sh --browser --judge --ray
	touch $(STAMP) $@

setup: $(STAMP)

demo: setup
	mkdir -p out
	$(BIN)/stream-cari process $(DEMO_INPUT) -o out/demo.mp4 --report out/demo_report.json

test: $(TEST_STAMP)
	$(BIN)/python -m pytest

# The benchmarks' independent judge (dlib) is an extra of its own, never a dependency of the package.
bench: setup
	VENV=$(VENV) bash scripts/setup.sh --judge
	$(BIN)/python -m benchmarks.round_trip $(DEMO_INPUT)
	$(BIN)/python -m benchmarks.landmark_accuracy
	$(BIN)/python -m benchmarks.tracking_jitter
	$(BIN)/python -m benchmarks.stage_timing
	$(BIN)/python -m benchmarks.fit_synthetic
	$(BIN)/python -m benchmarks.caricature_quality

recordings: setup
	$(BIN)/python -m pip install -q -e ".[recordings]"
	$(BIN)/python recordings/make_recordings.py

clean:
	rm -rf out benchmarks/results .pytest_cache
