"""A wheel works outside the repository: it carries configs/ (the model cfg and the recipes) and
trains from them, as ``pip install .`` and ``pipx install .`` give a user."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    return done


def test_a_wheel_installed_elsewhere_trains(tmp_path):
    """Build the wheel (no network: this venv's setuptools), install it alone into a folder
    outside the repository, and from there: ``vswarm --help``, and one batch of training on
    a tiny synthetic set, with the wheel's own cfg and recipe."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(ROOT),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
        ],
        tmp_path,
        env,
    )
    (wheel,) = (tmp_path / "dist").glob("vswarm_train-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    recipes = {f"vswarm_train/configs/{name}.yaml" for name in ("paper", "short", "scratch")}
    assert recipes <= set(names)
    assert "vswarm_train/configs/yolov3-tiny.cfg" in names
    page = {f"vswarm_train/review/static/review.{ext}" for ext in ("html", "js")}
    assert page <= set(names)  # the review page, served from the package
    site = tmp_path / "site"
    run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(site),
            str(wheel),
        ],
        tmp_path,
        env,
    )
    env["PYTHONPATH"] = str(site)  # ahead of the editable install of this checkout
    work = tmp_path / "user"
    work.mkdir()
    where = run(
        [sys.executable, "-c", "import vswarm_train.shipped as s; print(s.MODEL_CFG)"], work, env
    )
    assert where.stdout.strip() == str(site / "vswarm_train" / "configs" / "yolov3-tiny.cfg")
    assert "train" in run([str(site / "bin" / "vswarm"), "--help"], work, env).stdout
    vswarm = [sys.executable, "-m", "vswarm_train"]
    run([*vswarm, "synth", "ds", "--dataset", "--images", "5", "--size", "160x120"], work, env)
    trained = run(
        [
            *vswarm,
            "train",
            "--data",
            "ds/data.yaml",
            "--epochs",
            "1",
            "--batch",
            "4",
            "--img",
            "128",
            "--workers",
            "0",
            "--name",
            "w",
        ],
        work,
        env,
    )
    # from scratch: scratch.yaml, which reads its base short.yaml beside it inside the wheel
    assert "recipe auto -> scratch" in trained.stdout
    assert (work / "runs" / "train" / "w" / "weights" / "last.pt").exists()
