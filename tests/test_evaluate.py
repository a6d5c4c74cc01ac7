"""`vswarm eval` end to end: every exported format scores alike, curves and previews, bad input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch


def _random_checkpoint(path: Path) -> Path:
    from vswarm_train.darknet import build_model

    torch.manual_seed(0)
    torch.save({"model": build_model(CFG).state_dict()}, path)
    return path


CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"
QUIET = {"log": lambda _: None}


def test_eval_scores_every_exported_format_alike(tmp_path):
    """A checkpoint, its flight-stack .pt + .cfg, its Darknet .weights + .cfg and its ONNX file,
    and the checkpoint run through onnxruntime, scored on the same images: the same AP and the
    same predictions to 1e-3. sizes.csv has one row per size (320x240 runs padded to 320x256)."""
    import json

    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.export import ExportConfig, export
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 10, 4, FlightConfig(width=320, height=240))
    weights = _random_checkpoint(tmp_path / "w.pt")
    ecfg = ExportConfig(
        formats=("vswarm", "onnx", "darknet"), project=tmp_path, width=256, height=192
    )
    export(weights, CFG, ecfg, **QUIET)
    common = {"width": 256, "height": 192, "project": tmp_path / "ev", "batch": 4}
    source = run_eval(
        weights, data, CFG, EvalConfig(**common, sizes=((320, 240), (256, 192))), **QUIET
    )
    runs = [
        run_eval(tmp_path / "exp" / "yolov3_tiny.onnx", data, CFG, EvalConfig(**common), **QUIET),
        run_eval(
            tmp_path / "exp" / "yolov3_tiny.pt",
            data,
            tmp_path / "exp" / "yolov3_tiny.cfg",
            EvalConfig(**common),
            **QUIET,
        ),
        run_eval(
            tmp_path / "exp" / "yolov3_tiny.weights",
            data,
            tmp_path / "exp" / "yolov3_tiny.cfg",
            EvalConfig(**common),
            **QUIET,
        ),
        run_eval(weights, data, CFG, EvalConfig(**common, runtime="onnxruntime"), **QUIET),
    ]
    assert [r.metrics["runtime"] for r in runs] == [
        "onnxruntime",
        "pytorch",
        "pytorch",
        "onnxruntime",
    ]
    assert source.metrics["images"] == 2
    predictions = json.loads((source.run_dir / "predictions.json").read_text())
    assert predictions
    for run in runs:
        assert run.metrics["AP50"] == pytest.approx(source.metrics["AP50"], abs=1e-6)
        other = json.loads((run.run_dir / "predictions.json").read_text())
        assert len(other) == len(predictions)
        assert (
            max(abs(x["score"] - y["score"]) for x, y in zip(predictions, other, strict=True))
            < 1e-3
        )
    rows = (source.run_dir / "sizes.csv").read_text().splitlines()
    assert rows[0].startswith("size,AP50") and [r.split(",")[0] for r in rows[1:]] == [
        "320x240",
        "256x192",
    ]
    assert [
        r["size"] for r in json.loads((source.run_dir / "metrics.json").read_text())["sizes"]
    ] == ["320x240", "256x192"]


def test_eval_writes_curve_and_previews_with_true_boxes(tmp_path):
    """pr_curve.png and sizes.png open as images; val_batch0_pred.jpg is the first batch of 4
    at the input size (two tiles across) with the true boxes drawn in green where the labels
    put them."""
    import cv2

    from vswarm_train.data import load_split
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 20, 2, FlightConfig(width=320, height=240))
    r = run_eval(
        _random_checkpoint(tmp_path / "w.pt"),
        data,
        CFG,
        EvalConfig(width=320, height=256, project=tmp_path / "ev", sizes=((160, 128),), previews=1),
        **QUIET,
    )
    run = r.run_dir
    for name in ("pr_curve.png", "sizes.png"):
        assert cv2.imread(str(run / name)) is not None
    assert not (run / "val_batch1_pred.jpg").exists()
    sheet = cv2.imread(str(run / "val_batch0_pred.jpg"))
    assert sheet.shape == (256, 4 * 320, 3)
    labels = load_split(data, "val").labels[:4]
    k, row = next((k, lab[0]) for k, lab in enumerate(labels) if len(lab))
    _, cx, cy, w, _ = row
    x1 = int((cx - w / 2) * 320) + 320 * k
    y_mid = int(cy * 256)
    edge = sheet[max(y_mid - 1, 0) : y_mid + 2, max(x1 - 1, 0) : x1 + 2].reshape(-1, 3).astype(int)
    assert any(g > 150 and b < 100 and red < 100 for b, g, red in edge)  # JPEG: nearly green


def test_eval_rejects_bad_input_with_one_line(tmp_path):
    """A class id out of range names the label file and line; an ONNX file at another input
    size, a runtime we do not have and a missing weights file each say what is wrong."""
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.formats import FormatError
    from vswarm_train.runtime import EvalError
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    weights = _random_checkpoint(tmp_path / "w.pt")
    bad_label = sorted((tmp_path / "ds" / "labels" / "val").glob("*.txt"))[0]
    good = bad_label.read_text()
    bad_label.write_text("3 0.5 0.5 0.1 0.1\n")
    config = EvalConfig(width=160, height=128, project=tmp_path / "ev")
    with pytest.raises(FormatError, match=f"{bad_label}:1: class 3"):
        run_eval(weights, data, CFG, config, **QUIET)
    bad_label.write_text(good)
    with pytest.raises(EvalError, match="unknown runtime 'tensorrt'"):
        run_eval(weights, data, CFG, dataclasses.replace(config, runtime="tensorrt"), **QUIET)
    with pytest.raises(EvalError, match=r"nope\.pt: no such file"):
        run_eval(tmp_path / "nope.pt", data, CFG, config, **QUIET)
    from vswarm_train.export import ExportConfig, export

    export(
        weights,
        CFG,
        ExportConfig(formats=("onnx",), project=tmp_path, width=160, height=128),
        **QUIET,
    )
    onnx_file = tmp_path / "exp" / "yolov3_tiny.onnx"
    with pytest.raises(EvalError, match=r"cannot sweep 320x240; sweep with the \.pt"):
        run_eval(onnx_file, data, CFG, dataclasses.replace(config, sizes=((320, 240),)), **QUIET)
    with pytest.raises(EvalError, match="exported for 160x128 input, asked for 320x240"):
        run_eval(
            tmp_path / "exp" / "yolov3_tiny.onnx",
            data,
            CFG,
            dataclasses.replace(config, width=320, height=240),
            **QUIET,
        )


@pytest.mark.skipif(torch.cuda.is_available(), reason="the error is for machines without CUDA")
def test_eval_on_missing_cuda_says_so(tmp_path):
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.runtime import EvalError
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    config = EvalConfig(width=160, height=128, project=tmp_path / "ev", device="cuda:0")
    with pytest.raises(EvalError, match="cuda:0: CUDA is not available"):
        run_eval(_random_checkpoint(tmp_path / "w.pt"), data, CFG, config, **QUIET)


def test_eval_without_predictions_scores_zero(tmp_path):
    """A threshold no untrained detection reaches: AP 0, no crash, an empty predictions file;
    the synthetic val split holds background images without boxes. Every drone is counted
    as not found, in metrics.json and in the summary."""
    import json

    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 6, 1, FlightConfig(width=160, height=120))
    lines = []
    r = run_eval(
        _random_checkpoint(tmp_path / "w.pt"),
        data,
        CFG,
        EvalConfig(conf=0.999, width=160, height=128, project=tmp_path / "ev"),
        log=lines.append,
    )
    assert r.metrics["AP50"] == 0.0 and r.metrics["P"] == 0.0
    assert json.loads((r.run_dir / "predictions.json").read_text()) == []
    misses = json.loads((r.run_dir / "metrics.json").read_text())["misses"]
    n = r.metrics["boxes"]
    assert n > 0 and misses["confidence"] == r.metrics["recommended"]["confidence"]
    assert [misses[k] for k in ("boxes", "found", "off", "below", "missed")] == [n, 0, 0, 0, n]
    assert misses["side_ratio"] is None
    assert f"of {n} drones at confidence 0.50: 0 found," in lines[-1]


def test_eval_at_a_long_side_takes_the_data_aspect(tmp_path):
    """`--img 128` on 320x240 frames: the short side 128 x 240 / 320 = 96 (a multiple of 32
    already); metrics.json says the input and how it was found."""
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 10, 2, FlightConfig(width=320, height=240))
    cfg = EvalConfig(long_side=128, project=tmp_path / "ev", previews=0)
    r = run_eval(_random_checkpoint(tmp_path / "w.pt"), data, CFG, cfg, **QUIET)
    assert r.metrics["input"] == "128x96"
    assert r.metrics["input_from"] == "long side 128 at the data's 320x240"


def test_eval_at_a_long_side_names_a_first_image_it_cannot_read(tmp_path):
    """The input's aspect comes from the split's first image (``data.frame_size``, as training's
    validation sizes it): one it cannot decode is a one-line error naming that file."""
    from vswarm_train.evaluate import EvalConfig, run_eval
    from vswarm_train.formats import FormatError
    from vswarm_train.synth import FlightConfig, write_dataset

    data = write_dataset(tmp_path / "ds", 10, 2, FlightConfig(width=320, height=240))
    first = sorted((tmp_path / "ds" / "images" / "val").rglob("*.png"))[0]
    first.write_bytes(b"not a png")
    cfg = EvalConfig(long_side=128, project=tmp_path / "ev", previews=0)
    with pytest.raises(FormatError, match=f"^{first}: cannot decode the image$"):
        run_eval(_random_checkpoint(tmp_path / "w.pt"), data, CFG, cfg, **QUIET)
