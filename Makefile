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

demo: install
	rm -rf $(DEMO)
	$(BIN)/vswarm synth $(DEMO)/flights --flights 2 --frames 150 --seed 1 --distractors
	$(BIN)/vswarm label $(DEMO)/flights/flight_000/flight.* $(DEMO)/flights/flight_001/flight.* \
		--name flight_000 --name flight_001 --val-flights flight_001 --out $(DEMO)/dataset
	$(BIN)/vswarm dataset compare $(DEMO)/dataset/labels/flight_000 \
		$(DEMO)/flights/flight_000/truth.json
	$(BIN)/vswarm train --data $(DEMO)/dataset/data.yaml --epochs 2 --batch 16 --img 320 \
		--workers 2 --name demo --exist-ok
	$(BIN)/vswarm eval --weights runs/train/demo/weights/last.pt --data $(DEMO)/dataset/data.yaml \
		--img 320x240 --sizes 320x240,512x384 --name demo --exist-ok
	$(BIN)/vswarm detect $(DEMO)/flights/flight_001/flight.* --weights runs/train/demo/weights/last.pt \
		--img 320x240 --name demo --exist-ok --show-fps
	$(BIN)/vswarm export --weights runs/train/demo/weights/last.pt --name demo --exist-ok
	@echo "preview (contact sheets): $(DEMO)/dataset/report/flight_000.png $(DEMO)/dataset/report/flight_001.png"
	@echo "training run (a 2-epoch smoke run, not a useful detector): runs/train/demo/"
	@echo "evaluation (metrics, PR curve, previews, sizes): runs/eval/demo/"
	@echo "detections on the val flight (video, YOLO txt, JSON lines): runs/detect/demo/"
	@echo "flight-stack files, ONNX, Darknet, TorchScript: runs/export/demo/"

bench: install
	-$(BIN)/python bench/label_quality.py
	-$(BIN)/python bench/label_speed.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
