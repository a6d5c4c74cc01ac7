"""``make bench``: every benchmark at a size a 2-core CPU finishes (13 minutes measured), and
``bench/RESULTS.md`` rewritten with each figure beside its baseline measured in the same run,
the ratio, the machine and the date.

    .venv/bin/python bench/run_all.py [--only NAME ...] [--out bench/RESULTS.md]

Each benchmark runs as its own process (its exit status and wall time are listed) and records
its figures through ``results.record``. Benchmarks that need ``../shared`` (the twelve Halmstad
clips, the COCO weights) are listed as not run where it is absent; ``train_gpu.sh`` runs where
torch sees a CUDA device.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

BENCH = Path(__file__).resolve().parent
SHARED = BENCH.parents[1] / "shared"
COCO = SHARED / "weights" / "yolov3-tiny.weights"
# From the COCO weights, the paper's way and the README's: 6 epochs from scratch find nothing
# on 240 images (AP 0 with either recipe, RESULTS.md of 2026-12-16 and -21), which tells nothing.
TRAIN_QUALITY = (
    "train_quality.py --images 300 --epochs 6 --weights ../../shared/weights/yolov3-tiny.weights"
    " --recipe auto --baseline-recipe paper"
)
# (name, command after the interpreter, needs ../shared): the sizes of a quick run.
BENCHMARKS = [
    ("label_speed", ["label_speed.py", "--frames", "300", "--repeats", "2"], False),
    ("label_quality", ["label_quality.py", "--flights", "2", "--frames", "200"], True),
    ("label_identity", ["label_identity.py", "--check", "label_identity.json"], False),
    ("train_speed", ["train_speed.py"], False),
    ("train_identity", ["train_identity.py", "--check", "train_identity.txt"], False),
    ("train_quality", TRAIN_QUALITY.split(), True),
    ("autolabel_train", ["autolabel_train.py", "--epochs", "3", "--every", "15", "--hand"], True),
    ("eval_speed", ["eval_speed.py", "--images", "400"], True),
    ("infer_speed", ["infer_speed.py", "--repeats", "10"], False),
    ("localize_accuracy", ["localize_accuracy.py", "--flights", "2", "--frames", "150"], False),
    ("simulate_speed", ["simulate_speed.py"], False),
]


def cpu_model() -> str:
    for line in (
        Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []
    ):
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def run(name: str, argv: list[str], results: Path) -> dict:
    env = dict(os.environ, VSWARM_BENCH_RESULTS=str(results), PYTHONPATH=str(BENCH))
    command = [sys.executable, *argv] if argv[0].endswith(".py") else ["bash", *argv]
    print(f"== {name}: {' '.join(argv)}", flush=True)
    t0, before = time.perf_counter(), cpu_ticks()
    done = subprocess.run(command, cwd=BENCH, env=env)
    after = cpu_ticks()
    total = sum(after) - sum(before)
    return {
        "name": name,
        "argv": argv,
        "status": done.returncode,
        "seconds": time.perf_counter() - t0,
        "stolen": (after[7] - before[7]) / total if total and len(after) > 7 else None,
    }


def cpu_ticks() -> list[int]:
    """The machine's CPU time counters (/proc/stat, Linux; [] elsewhere): user, nice, system,
    idle, iowait, irq, softirq, steal, ... The 8th, steal, is time a virtual machine's
    host gave to others: where it is high, speed figures read low."""
    stat = Path("/proc/stat")
    return [int(v) for v in stat.read_text().splitlines()[0].split()[1:]] if stat.exists() else []


def markdown(runs: list[dict], rows: list[dict], skipped: list[tuple[str, str]]) -> str:
    lines = [
        "# Benchmark results",
        "",
        f"Written by `make bench` (`bench/run_all.py`) on {datetime.date.today().isoformat()}: "
        f"{os.cpu_count()} cores, {cpu_model()}, torch {torch.__version__}, Python "
        f"{platform.python_version()}. Each figure's baseline is measured in the same run; the "
        "ratio is figure / baseline. Rerun `make bench` to rewrite this file.",
        "",
        "| benchmark | figure | value | baseline (same run) | baseline value | ratio | target |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        base = r["baseline_value"]
        ratio = f"{r['value'] / base:.3f}" if base else "-"
        figure = r["figure"].replace("|", "\\|")  # a table cell holds no bare pipe
        lines.append(
            f"| {r['bench']} | {figure} | {r['value']:.4g} {r['unit']} | "
            f"{r['baseline'] or 'none (judged by its target)'} | "
            f"{'-' if base is None else f'{base:.4g} ' + r['unit']} | {ratio} | "
            f"{r['target'] or '-'} |"
        )
    lines += [
        "",
        "CPU stolen: the share of the machine's CPU time its virtual machine's host gave to "
        "others during the benchmark (/proc/stat steal); speed figures read low where it is high.",
        "",
        "| benchmark | command | exit status | wall time | CPU stolen |",
        "|---|---|---|---|---|",
    ]
    for r in runs:
        stolen = "-" if r["stolen"] is None else f"{r['stolen']:.1%}"
        lines.append(
            f"| {r['name']} | `{' '.join(r['argv'])}` | {r['status']} | "
            f"{r['seconds'] / 60:.1f} min | {stolen} |"
        )
    for name, why in skipped:
        lines.append(f"| {name} | not run | - | {why} | - |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="benchmark names")
    parser.add_argument("--out", type=Path, default=BENCH / "RESULTS.md")
    args = parser.parse_args()
    runs, skipped = [], []
    plan = [b for b in BENCHMARKS if args.only is None or b[0] in args.only]
    if torch.cuda.is_available():
        plan.append(("train_gpu", ["train_gpu.sh"], False))
    else:
        skipped.append(("train_gpu", "no CUDA device on this machine"))
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "results.jsonl"
        results.touch()
        for name, argv, needs_shared in plan:
            if needs_shared and not COCO.exists():
                skipped.append((name, f"needs {SHARED}"))
                continue
            runs.append(run(name, argv, results))
        rows = [json.loads(line) for line in results.read_text().splitlines()]
    text = markdown(runs, rows, skipped)
    tmp_out = args.out.with_name(f".{args.out.name}.{os.getpid()}.tmp")
    tmp_out.write_text(text)
    tmp_out.replace(args.out)
    print(f"written: {args.out}")
    return max((r["status"] for r in runs), default=0)


if __name__ == "__main__":
    sys.exit(main())
