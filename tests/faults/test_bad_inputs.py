"""Bad inputs: each a one-line error naming the file and the problem, a non-zero exit, and the
dataset already there byte for byte as it was. Files from elsewhere are data, never code."""

from __future__ import annotations

import hashlib
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from vswarm_train import cli
from vswarm_train.data import load_split
from vswarm_train.formats import FormatError, read_yolo
from vswarm_train.label.autolabel import label_dataset
from vswarm_train.label.config import LabelConfig
from vswarm_train.synth import FlightConfig, write_dataset, write_flight

pytestmark = pytest.mark.faults
runner = CliRunner()


def digest(root: Path) -> dict[str, str]:
    """Every file under ``root`` with the sha256 of its bytes."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def one_line_error(output: str) -> str:
    """The output's error, asserted to be one line and no traceback."""
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in output, output
    return errors[0]


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    cfg = FlightConfig(frames=70, width=320, height=240)
    return write_flight(tmp_path_factory.mktemp("bad-flight") / "f", cfg, seed=3)


@pytest.fixture(scope="module")
def labelled(flight, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bad-ds") / "ds"
    label_dataset([flight], out, LabelConfig(), names=["f0"])
    return out


@pytest.fixture
def dataset(labelled, tmp_path) -> Path:
    """A copy of a labelled dataset, to be left as it is."""
    return Path(shutil.copytree(labelled, tmp_path / "ds"))


@pytest.fixture(scope="module")
def random_bytes(tmp_path_factory) -> dict[str, Path]:
    """50 kB of random bytes under each suffix a user might hand us."""
    root = tmp_path_factory.mktemp("random")
    data = np.random.default_rng(0).bytes(50_000)
    files = {}
    for suffix in (".bag", ".png", ".weights", ".onnx", ".cfg", ".pt"):
        files[suffix] = root / f"random{suffix}"
        files[suffix].write_bytes(data)
    return files


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bad-tiny")
    return write_dataset(
        root, 6, 1, FlightConfig(width=160, height=120, min_range=1.5, max_range=3)
    )


def _commands(random_bytes: dict[str, Path], tiny: Path, dataset: Path):
    train = [
        "train",
        "--data",
        str(tiny),
        "--epochs",
        "1",
        "--batch",
        "2",
        "--img",
        "128",
        "--workers",
        "0",
    ]
    return [
        (["label", str(random_bytes[".bag"]), "--out", str(dataset)], "cannot read as a ROS bag"),
        (["label", str(random_bytes[".png"]), "--out", str(dataset)], "not an image OpenCV can"),
        ([*train, "--weights", str(random_bytes[".weights"])], "match neither this cfg"),
        ([*train, "--weights", str(random_bytes[".pt"])], "not a checkpoint of plain tensors"),
        ([*train, "--cfg", str(random_bytes[".cfg"])], "cannot build the network"),
        (
            [
                "eval",
                "--weights",
                str(random_bytes[".onnx"]),
                "--data",
                str(tiny),
                "--img",
                "160x128",
            ],
            "onnxruntime cannot load it",
        ),
        (["detect", str(random_bytes[".bag"]), "--weights", "x.pt"], "cannot read as a ROS bag"),
        (["export", "--weights", str(random_bytes[".onnx"])], "match neither this cfg"),
    ]


@pytest.mark.parametrize("case", range(8))
def test_random_bytes_under_any_name_are_refused(
    case, random_bytes, tiny, dataset, tmp_path, monkeypatch
):
    """Random bytes named .bag, .png, .weights, .pt, .onnx, .cfg: one line naming the file and
    what it is not, exit 1, the dataset untouched and no run folder left."""
    monkeypatch.chdir(tmp_path)
    before = digest(dataset)
    args, problem = _commands(random_bytes, tiny, dataset)[case]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 1
    line = one_line_error(result.output)
    named = next(a for a in args if a.startswith(str(random_bytes[".bag"].parent)))
    assert named in line and problem in line, line
    assert digest(dataset) == before
    assert not (tmp_path / "runs").exists()  # a bad input leaves no run folder behind


def test_a_checkpoint_that_runs_code_when_unpickled_is_refused(tmp_path, tiny, monkeypatch):
    """A .pt whose pickle calls os.system on load: every command that reads weights refuses it
    (torch.load with weights_only=True) and the command never runs."""
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    evil = tmp_path / "evil.pt"
    torch.save({"model": Payload()}, evil)
    pickle.loads(pickle.dumps(Payload()))  # the payload is live: a plain unpickler runs it,
    assert marker.exists()
    marker.unlink()  # so a refusal below is the loaders' doing
    monkeypatch.chdir(tmp_path)
    for args in (
        [
            "train",
            "--data",
            str(tiny),
            "--epochs",
            "1",
            "--batch",
            "2",
            "--img",
            "128",
            "--workers",
            "0",
            "--weights",
            str(evil),
        ],
        ["eval", "--weights", str(evil), "--data", str(tiny), "--img", "160x128"],
        ["export", "--weights", str(evil)],
        ["detect", str(tiny.parent / "images" / "val"), "--weights", str(evil)],
    ):
        result = runner.invoke(cli.app, args)
        assert result.exit_code == 1, args
        assert str(evil) in one_line_error(result.output)
        assert not marker.exists(), args


def test_a_video_cut_short_keeps_the_frames_before_the_cut(tmp_path):
    """An MJPG video cut in half: the frames before the cut are labelled, and one warning says
    where the video stops and how many frames are missing."""
    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    rng = np.random.default_rng(0)
    for k in range(80):
        frame = np.full((240, 320, 3), 120, np.uint8)
        frame += rng.integers(0, 3, frame.shape, dtype=np.uint8)
        cv2.circle(frame, (40 + 3 * k, 100 + k % 7), 6, (30, 30, 30), -1)
        writer.write(frame)
    writer.release()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    result = runner.invoke(cli.app, ["label", str(cut), "--out", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "cut.avi: cut short: no frame decodes from frame" in text
    first_missing = int(text.split("no frame decodes from frame ")[1].split()[0])
    assert 20 < first_missing < 60 and f"({80 - first_missing} of its 80 frames missing)" in text
    labelled = sorted((tmp_path / "ds" / "images" / "cut").glob("*.png"))
    assert labelled and all(int(p.stem.split("_")[1]) < first_missing for p in labelled)


def test_an_image_folder_with_a_text_file(tmp_path, flight):
    """A README.txt among the frames is not an image and is passed over; a text file named like
    a frame is a corrupt frame: a warning naming it, counted, and the other frames labelled."""
    folder = tmp_path / "frames"
    folder.mkdir()
    cap = cv2.VideoCapture(str(flight))
    for k in range(70):
        ok, image = cap.read()
        assert ok
        cv2.imwrite(str(folder / f"frame_{k:03d}.png"), image)
    (folder / "README.txt").write_text("flight notes\n")
    (folder / "frame_040.png").write_text("not an image\n")
    result = runner.invoke(
        cli.app, ["label", str(folder), "--fps", "10", "--out", str(tmp_path / "ds")]
    )
    assert result.exit_code == 0, result.output
    assert "frame_040.png: corrupt frame skipped" in result.output
    rows = (tmp_path / "ds" / "report" / "frames.csv").read_text().splitlines()
    assert len(rows) == 1 + 69  # header, then every frame but the corrupt one


LABELS = {
    "nan": ("0 nan 0.5 0.1 0.1\n", "invalid values"),
    "negative": ("0 -0.2 0.5 0.1 0.1\n", "box outside [0, 1]"),
    "above-one": ("0 0.5 1.3 0.1 0.1\n", "box outside [0, 1]"),
    "extra-column": ("0 0.5 0.5 0.1 0.1 0.9\n", "expected the 5 columns 'class cx cy w h', got 6"),
    "missing-column": ("0 0.5 0.5 0.1\n", "expected the 5 columns 'class cx cy w h', got 4"),
    "not-text": (None, "not a text file"),
}


@pytest.mark.parametrize("kind", LABELS)
def test_a_malformed_label_file_is_named_with_its_line(kind, tmp_path, monkeypatch):
    """`vswarm train` on a dataset with one bad label file: one line naming file:line and the
    problem, exit 1, no run written; --skip-bad trains on the rest, naming the file it left."""
    data = write_dataset(tmp_path / "d", 6, 4, FlightConfig(width=160, height=120))
    bad = sorted((tmp_path / "d" / "labels" / "train").glob("*.txt"))[0]
    text, problem = LABELS[kind]
    if kind == "not-text":
        bad.write_bytes(b"\xff\xfe\x00garbage")
    else:
        bad.write_text(text)
    monkeypatch.chdir(tmp_path)
    args = [
        "train",
        "--data",
        str(data),
        "--epochs",
        "1",
        "--batch",
        "2",
        "--img",
        "128",
        "--workers",
        "0",
        "--name",
        "r",
    ]
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 1
    line = one_line_error(result.output)
    assert str(bad) in line and problem in line, line
    assert not (tmp_path / "runs").exists()
    skipped = runner.invoke(cli.app, [*args, "--skip-bad", "--exist-ok"])
    assert skipped.exit_code == 0, skipped.output
    assert f"warning:skipped{bad}:" in "".join(skipped.output.split())  # wrapped by rich


def test_crlf_a_byte_order_mark_and_an_empty_file_are_read_as_meant(tmp_path):
    """Windows line ends and a UTF-8 BOM (what Notepad writes) give the same boxes as a plain
    file; an empty file is an image with no drone (a negative), not an error."""
    plain = tmp_path / "plain.txt"
    plain.write_text("0 0.5 0.5 0.1 0.2\n0 0.25 0.75 0.05 0.05\n")
    crlf = tmp_path / "crlf.txt"
    crlf.write_bytes(plain.read_bytes().replace(b"\n", b"\r\n"))
    bom = tmp_path / "bom.txt"
    bom.write_bytes(b"\xef\xbb\xbf" + crlf.read_bytes())
    empty = tmp_path / "empty.txt"
    empty.write_bytes(b"")
    assert read_yolo(crlf) == read_yolo(bom) == read_yolo(plain) and len(read_yolo(plain)) == 2
    assert read_yolo(empty) == []


def test_a_dataset_yaml_leading_outside_its_dataset(tmp_path):
    """Ultralytics' convention: ``path`` is the dataset root (absolute, or relative to the
    YAML's folder) and may be anywhere; train/val entries are relative to it and may not leave
    it: ``..`` or an absolute path elsewhere is refused, naming the YAML."""
    data = write_dataset(tmp_path / "ds", 4, 5, FlightConfig(width=160, height=120))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    for entry in ("../elsewhere", str(elsewhere), "images/../../elsewhere"):
        doc = yaml.safe_load(data.read_text())
        doc["train"] = [entry]
        bad = tmp_path / "bad.yaml"
        bad.write_text(yaml.safe_dump(doc))
        with pytest.raises(FormatError, match=r"bad\.yaml: path .* escapes its dataset folder"):
            load_split(bad, "train")
    moved = tmp_path / "configs"
    moved.mkdir()
    doc = yaml.safe_load(data.read_text())
    doc["path"] = "../ds"  # relative to the YAML's own folder
    (moved / "data.yaml").write_text(yaml.safe_dump(doc))
    assert len(load_split(moved / "data.yaml", "train").images) == 3


def _mount_tmpfs(target: Path, options: str) -> bool:
    target.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)], capture_output=True
    )
    return done.returncode == 0


def _vswarm(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vswarm_train", *args], capture_output=True, text=True, timeout=300
    )


def test_an_output_folder_on_a_read_only_file_system(tmp_path, flight):
    target = tmp_path / "ro"
    if not _mount_tmpfs(target, "ro,size=64k"):
        pytest.skip("cannot mount a read-only tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        done = _vswarm(["label", str(flight), "--out", str(target / "ds")])
        assert done.returncode == 1
        assert one_line_error(done.stderr) == f"error: {target / 'ds'}: Read-only file system"
    finally:
        subprocess.run(["umount", str(target)], check=True)


def test_a_full_disk_loses_nothing(tmp_path, labelled, flight):
    """A dataset on a tmpfs a quarter larger than its one flight: labelling another fills the
    disk. One line names the file that could not be written; the dataset is byte for byte as
    it was, with no temporary left."""
    target = tmp_path / "small"
    blocks = sum(-(-p.stat().st_size // 4096) + 1 for p in labelled.rglob("*"))  # 4 kB pages
    if not _mount_tmpfs(target, f"size={blocks * 5}k"):
        pytest.skip("cannot mount a small tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        dataset = Path(shutil.copytree(labelled, target / "ds"))
        before = digest(dataset)
        done = _vswarm(["label", str(flight), "--name", "f1", "--out", str(dataset)])
        assert done.returncode == 1
        line = one_line_error(done.stderr)
        assert line.startswith(f"error: {dataset}/") and line.endswith("No space left on device")
        assert digest(dataset) == before
        assert not [p for p in dataset.rglob("*") if ".tmp" in p.name]
    finally:
        subprocess.run(["umount", str(target)], check=True)
