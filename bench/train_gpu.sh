#!/usr/bin/env bash
# Prepared CUDA check (issue 3): two epochs with mixed precision on a synthetic dataset it
# generates, global batch 64 at 512 px (square mosaics; validation letterboxes 720x540 frames
# to 512x384); prints images/s, peak GPU memory and the data loader's share of step time.
#   bash bench/train_gpu.sh [images] [workers]
# Needs a CUDA build of torch: make install TORCH_SPEC=torch (or an existing CUDA torch).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
IMAGES=${1:-1024}
WORKERS=${2:-8}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
"$PY" - "$WORK" "$IMAGES" "$WORKERS" <<'PYEOF'
import sys, time
from pathlib import Path
import torch
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import Hyp, TrainConfig, train

work, images, workers = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
assert torch.cuda.is_available(), "no CUDA device"
print(f"torch {torch.__version__}, {torch.cuda.get_device_name(0)}")
t0 = time.time()
data = write_dataset(work / "ds", images, 0, FlightConfig())
print(f"synthetic dataset: {images} images in {time.time() - t0:.0f} s")
rows = []
cfg = TrainConfig(data=data, epochs=2, batch=64, img=512, device="cuda", workers=workers,
                  project=work / "runs", name="gpu", val_every=2)
torch.cuda.reset_peak_memory_stats()
result = train(cfg, Hyp(), log=lambda m: (print(m), rows.append(m)))
print(f"peak GPU memory: {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB")
print("per-epoch lines above give img/s and the data loader's share of step time")
PYEOF
