# vswarm-train: `make install`, `make test` (`make test-faults`: the fault suite alone), `make demo`,
# `make lint`, `make bench`.
PYTHON ?= python3
VENV ?= .venv
# CPU build from this machine's disk; a GPU user overrides, e.g. make install TORCH_SPEC=torch
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin
DEMO := data/demo

.PHONY: install test test-faults lint format demo bench clean

$(BIN)/vswarm: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/pip install --quiet -e '.[test]'
	@touch $@

install: $(BIN)/vswarm

test: install
	$(BIN)/python -m pytest -q

test-faults: install
	$(BIN)/python -m pytest -q -m faults

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: install
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The demo: five synthetic tripod flights with distractors (a walker, a swaying tree), four to
# train on and one held out; label, check the labels against truth, train from scratch with the
# short-run recipe, evaluate, detect and export the held-out flight, measure its range and
# bearing errors and fly three simulated drones on them, then print the summary.
# About 10 min on 2 CPU cores.
DEMO_FLIGHTS := flight_000 flight_001 flight_002 flight_003 flight_004
DEMO_HELD_OUT := flight_004
demo: install
	rm -rf $(DEMO) runs/train/demo runs/eval/demo runs/detect/demo runs/export/demo \
		runs/localize/demo runs/simulate/demo
	$(BIN)/vswarm synth $(DEMO)/flights --flights 5 --frames 150 --seed 1 --size 320x240 \
		--max-range 7 --distractors
	$(BIN)/vswarm label $(foreach f,$(DEMO_FLIGHTS),$(DEMO)/flights/$(f)/flight.*) \
		$(foreach f,$(DEMO_FLIGHTS),--name $(f)) --val-flights $(DEMO_HELD_OUT) --out $(DEMO)/dataset
	$(BIN)/vswarm dataset compare $(DEMO)/dataset/labels/flight_000 \
		$(DEMO)/flights/flight_000/truth.json
	$(BIN)/vswarm train --data $(DEMO)/dataset/data.yaml --recipe short --epochs 6 --batch 16 \
		--img 320 --workers 2 --cache --name demo
	$(BIN)/vswarm eval --weights runs/train/demo/weights/best.pt --data $(DEMO)/dataset/data.yaml \
		--img 320x240 --sizes 320x240,512x384 --name demo
	$(BIN)/vswarm detect $(DEMO)/flights/$(DEMO_HELD_OUT)/flight.* --source-name $(DEMO_HELD_OUT) \
		--weights runs/train/demo/weights/best.pt --img 320x240 --name demo --show-fps
	$(BIN)/vswarm export --weights runs/train/demo/weights/best.pt --name demo
	$(BIN)/vswarm localize $(DEMO)/flights/$(DEMO_HELD_OUT)/flight.* \
		--truth $(DEMO)/flights/$(DEMO_HELD_OUT)/truth.json \
		--camera $(DEMO)/flights/$(DEMO_HELD_OUT)/camera.yaml \
		--weights runs/train/demo/weights/best.pt --img 320x240 --name demo
	$(BIN)/vswarm simulate --sensor ideal --sensor runs/localize/demo/sensor.yaml --agents 3 \
		--seeds 3 --name demo
	@$(BIN)/python -m vswarm_train.demo $(DEMO) --held-out $(DEMO_HELD_OUT)

bench: install
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
