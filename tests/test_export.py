"""`vswarm export`: the flight-stack file, ONNX for TensorRT, Darknet and TorchScript, verified."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
import pytest
import torch
import yaml

from vswarm_train.darknet import build_model
from vswarm_train.export import TENSORRT_OPS, ExportConfig, ExportError, export, output_difference

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A checkpoint like train's: random weights with non-trivial BN statistics under 'ema'."""
    torch.manual_seed(0)
    model = build_model(CFG)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
    path = tmp_path_factory.mktemp("ckpt") / "best.pt"
    torch.save({"ema": model.state_dict(), "model": model.state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory) -> Path:
    project = tmp_path_factory.mktemp("export")
    export(
        checkpoint,
        CFG,
        ExportConfig(project=project, name="e", height=192, width=256),
        log=lambda m: None,
    )
    return project / "e"


def test_flight_stack_file(exported):
    """Legacy (non-zip) format, {'model': state_dict}, 70 float32 keys, strict load + fuse."""
    path = exported / "yolov3_tiny.pt"
    assert path.read_bytes()[:2] != b"PK"
    state = torch.load(path, map_location="cpu", weights_only=True)
    assert set(state) == {"model"} and len(state["model"]) == 70
    assert all(v.dtype in (torch.float32, torch.int64) for v in state["model"].values())
    model = build_model(exported / "yolov3_tiny.cfg")
    model.load_state_dict(state["model"], strict=True)
    model.eval().fuse()
    assert model(torch.rand(1, 3, 384, 512)).shape == (1, 2880, 6)


def test_onnx_opset_operators_and_outputs(exported, checkpoint):
    graph = onnx.load(str(exported / "yolov3_tiny.onnx"))
    onnx.checker.check_model(graph)
    assert max(o.version for o in graph.opset_import if o.domain in ("", "ai.onnx")) == 11
    assert {n.op_type for n in graph.graph.node} <= TENSORRT_OPS
    session = onnxruntime.InferenceSession(str(exported / "yolov3_tiny.onnx"))
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, inp.shape, out.name) == ("images", [4, 3, 192, 256], "detections")
    x = torch.rand(4, 3, 192, 256)
    model = build_model(CFG)
    model.load_state_dict(torch.load(checkpoint, weights_only=True)["ema"])
    with torch.no_grad():
        expected = model.eval()(x).numpy()
    got = session.run(None, {"images": x.numpy()})[0]
    assert got.shape == (4, 3 * (6 * 8 + 12 * 16), 6)
    assert np.abs(got - expected).max() < 1e-3


def test_onnx_graph_is_static(exported):
    """The tracer records shape arithmetic even at fixed shapes (Shape, Gather, Unsqueeze, Cast,
    and ConstantOfShape for ZeroPad2d's pads at opset 11); export folds it into constants, so
    TensorRT's parser sees only the layers and the decode. Nothing outside the ONNX domain."""
    graph = onnx.load(str(exported / "yolov3_tiny.onnx"))
    ops = {n.op_type for n in graph.graph.node}
    assert not ops & {"Shape", "Gather", "Unsqueeze", "Cast", "ConstantOfShape", "Identity"}
    assert ops >= {"Conv", "LeakyRelu", "MaxPool", "Pad", "Resize", "Concat", "Sigmoid", "Exp"}
    assert {n.domain for n in graph.graph.node} == {""}
    assert {o.domain for o in graph.opset_import} <= {"", "ai.onnx"}


def test_dynamic_batch_onnx_runs_any_batch(checkpoint, tmp_path):
    """--dynamic: the shape folding keeps the batch free; batches 1 and 3 give 1 and 3 rows of
    3 * (6 * 8 + 12 * 16) = 720 detections at 192x256."""
    export(
        checkpoint,
        CFG,
        ExportConfig(formats=("onnx",), dynamic=True, project=tmp_path, height=192, width=256),
        log=lambda _: None,
    )
    session = onnxruntime.InferenceSession(str(tmp_path / "exp" / "yolov3_tiny.onnx"))
    for batch in (1, 3):
        x = np.random.default_rng(0).random((batch, 3, 192, 256), np.float32)
        assert session.run(None, {"images": x})[0].shape == (batch, 720, 6)


def test_darknet_round_trip_is_exact(exported, checkpoint):
    from vswarm_train.darknet import load_darknet_weights

    assert (exported / "yolov3_tiny.weights").stat().st_size == 34_704_996
    a = build_model(CFG)
    a.load_state_dict(torch.load(checkpoint, weights_only=True)["ema"])
    b = build_model(CFG)
    load_darknet_weights(b, exported / "yolov3_tiny.weights")
    for k, v in a.state_dict().items():
        if not k.endswith("num_batches_tracked"):
            assert torch.equal(v, b.state_dict()[k]), k


def test_manifest(exported):
    manifest = json.loads((exported / "manifest.json").read_text())
    files = {f["file"] for f in manifest["files"]}
    assert {
        "yolov3_tiny.pt",
        "yolov3_tiny.cfg",
        "yolov3_tiny.onnx",
        "yolov3_tiny.weights",
        "yolov3_tiny.torchscript",
    } <= files
    # the checkpoint holds no validation: the paper's thresholds
    assert manifest["deploy"] == {"confidence": 0.5, "nms_iou": 0.6, "source": "paper"}
    node = yaml.safe_load((exported / "object_detection_node.yaml").read_text())
    assert node == {"confidence_threshold": 0.5, "iou_threshold": 0.6}
    assert all(len(f["sha256"]) == 64 and f["max_difference"] < 1e-4 for f in manifest["files"])
    assert manifest["input"]["shape"] == [4, 3, 192, 256]


def test_half_onnx_within_tolerance(checkpoint, tmp_path):
    m = export(
        checkpoint,
        CFG,
        ExportConfig(formats=("onnx",), project=tmp_path, half=True, height=96, width=128),
        log=lambda _: None,
    )
    (entry,) = m.manifest["files"]
    assert entry["half"] and not list(tmp_path.glob(".tmp-*"))


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [
        ({"formats": ("vswarm", "tflite")}, "unknown format 'tflite'"),
        ({"opset": 5}, "opset 5 cannot be honoured"),
    ],
)
def test_bad_requests(checkpoint, tmp_path, kwargs, problem):
    with pytest.raises(ExportError, match=problem):
        export(checkpoint, CFG, ExportConfig(project=tmp_path, **kwargs), log=lambda _: None)
    assert not any(tmp_path.iterdir())  # nothing half-written


def test_missing_weights_and_mismatched_cfg(tmp_path):
    with pytest.raises(ExportError, match="weights file not found"):
        export(tmp_path / "none.pt", CFG, ExportConfig(project=tmp_path), log=lambda _: None)
    other = tmp_path / "two.cfg"
    other.write_text(
        CFG.read_text().replace("classes=1", "classes=2").replace("filters=18", "filters=21")
    )
    torch.save({"model": build_model(other).state_dict()}, tmp_path / "two.pt")
    with pytest.raises(ExportError, match=r"module_list\.15\.Conv2d\.weight is \(21, 512, 1, 1\)"):
        export(tmp_path / "two.pt", CFG, ExportConfig(project=tmp_path), log=lambda _: None)


def test_recommended_threshold_is_the_checkpoints_best_f1(checkpoint, tmp_path):
    """Training keeps its validation's F1-best confidence in the checkpoint; export writes it
    for the flight stack, and an explicit ``confidence`` wins over it."""
    state = torch.load(checkpoint, weights_only=True)
    state["best_f1"] = {"confidence": 0.23, "P": 0.9, "R": 0.8, "F1": 0.847}
    validated = tmp_path / "validated.pt"
    torch.save(state, validated)
    small = {"project": tmp_path, "height": 64, "width": 64, "formats": ("vswarm",)}
    manifest = export(validated, CFG, ExportConfig(name="a", **small)).manifest
    assert manifest["deploy"]["confidence"] == 0.23
    assert manifest["deploy"]["validation"] == {"P": 0.9, "R": 0.8, "F1": 0.847}
    node = yaml.safe_load((tmp_path / "a" / "object_detection_node.yaml").read_text())
    assert node == {"confidence_threshold": 0.23, "iou_threshold": 0.6}
    given = ExportConfig(name="b", confidence=0.4, **small)
    assert export(validated, CFG, given).manifest["deploy"]["confidence"] == 0.4
    with pytest.raises(ValueError, match="confidence"):
        ExportConfig(confidence=1.5)


def test_large_decoded_boxes_verify_relative_to_their_size(tmp_path):
    """Decoded widths are exp(t_wh) x anchor px: a trained detector fed noise decodes some rows
    to 1e4-1e5 px, where float32 rounding alone differs by more than 1e-4 px between runtimes.
    Verification compares each value relative to its size (absolute below 1), so such a
    model exports. Hand-worked: PyTorch [0.5001, 1000.0] against [0.5, 1000.2] differ by
    1e-4 / 1 and 0.2 / 1000 = 2e-4, over the limit."""
    assert output_difference(np.array([0.5, 1000.2]), np.array([0.5001, 1000.0])) == pytest.approx(
        2e-4
    )
    torch.manual_seed(0)
    model = build_model(CFG)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.Conv2d) and m.out_channels == 18:  # the two heads
                m.bias.view(3, 6)[:, 2:4] = 6.0  # exp(6) = 403 anchors wide
    path = tmp_path / "wide.pt"
    torch.save({"ema": model.state_dict()}, path)
    config = ExportConfig(project=tmp_path, name="w", height=64, width=64, formats=("onnx",))
    manifest = export(path, CFG, config).manifest
    assert manifest["files"][0]["max_difference"] < 1e-4
