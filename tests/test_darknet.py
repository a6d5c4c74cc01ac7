"""Darknet cfg and .weights: round trip, the 80-class COCO transfer skipping heads, truncation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import WEIGHTS, require_shared
from vswarm_train.darknet import (
    build_model,
    cfg_text,
    load_darknet_weights,
    load_head_rows,
    load_weights_into,
    parse_cfg,
    parse_cfg_text,
    read_weights,
    save_darknet_weights,
    write_weights,
)
from vswarm_train.formats import FormatError
from vswarm_train.model import Darknet

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


def test_cfg_round_trip():
    blocks = parse_cfg(CFG)
    assert [b["type"] for b in blocks].count("yolo") == 2 and blocks[0]["type"] == "net"
    assert parse_cfg_text(cfg_text(blocks)) == blocks
    with pytest.raises(FormatError, match=r"x\.cfg:1"):
        parse_cfg_text("filters=3\n", "x.cfg")


def test_weights_round_trip_is_exact(tmp_path):
    """Our writer, then our reader: every tensor equal; 34,704,996 bytes for one class."""
    torch.manual_seed(0)
    a = build_model(CFG)
    for mod in a.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.normal_()
            mod.running_var.uniform_(0.5, 2)
    save_darknet_weights(a, tmp_path / "a.weights", seen=1234)
    assert (tmp_path / "a.weights").stat().st_size == 34_704_996
    wf = read_weights(tmp_path / "a.weights")
    assert wf.version == (0, 2, 5) and wf.seen == 1234
    b = build_model(CFG)
    report = load_darknet_weights(b, tmp_path / "a.weights")
    assert len(report.loaded) == 13 and not report.skipped
    sa, sb = a.state_dict(), b.state_dict()
    for k in sa:
        if not k.endswith("num_batches_tracked"):
            assert torch.equal(sa[k], sb[k]), k


def coco_like_weights(path: Path) -> Darknet:
    """An 80-class yolov3-tiny (heads of 255 = 3 x (5 + 80) filters) with random weights and
    head biases, written by our Darknet writer as the COCO ``yolov3-tiny.weights`` is laid out;
    returns it."""
    text = CFG.read_text().replace("classes=1", "classes=80").replace("filters=18", "filters=255")
    (path.parent / "coco.cfg").write_text(text)
    torch.manual_seed(5)
    model = build_model(path.parent / "coco.cfg")
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-1, 1)
                module.running_var.uniform_(0.5, 2)
        for i in model.head_indices():
            model.module_list[i].Conv2d.bias.uniform_(-1, 1)
    save_darknet_weights(model, path)
    return model


def test_coco_weights_transfer_skips_the_heads(tmp_path):
    """An 80-class Darknet file of the COCO layout (35,434,956 bytes, as the real one), written
    by our writer: 11 convolutions transferred, heads 15 and 22 (255 filters) skipped by shape
    and left initialised; every transferred tensor is the file's, BN statistics included."""
    coco = coco_like_weights(tmp_path / "coco.weights")
    assert (tmp_path / "coco.weights").stat().st_size == 35_434_956
    m = build_model(CFG)
    report = load_darknet_weights(m, tmp_path / "coco.weights")
    assert report.loaded == [0, 2, 4, 6, 8, 10, 12, 13, 14, 18, 21]
    assert report.skipped == [15, 22] and report.source_out_channels == {15: 255, 22: 255}
    ours, theirs = m.state_dict(), coco.state_dict()
    for key, tensor in ours.items():
        if key.startswith(("module_list.15.", "module_list.22.")):
            continue
        if not key.endswith("num_batches_tracked"):
            assert torch.equal(tensor, theirs[key]), key
    bias = m.module_list[15].Conv2d.bias.view(3, 6)
    assert torch.all(bias[:, 4] == -4.5) and torch.all(bias[:, 5] == 20.0)


def test_head_rows_start_the_heads_from_the_files_box_and_objectness_filters(tmp_path):
    """The 80-class file's heads have 85 filters an anchor (tx, ty, tw, th, obj, 80 classes),
    ours 6 (the same five, one class): channel a * 6 + k takes the file's a * 85 + k for k < 5,
    weights and bias, e.g. head 15's channel 8 (anchor 1, tw) the file's 87; each class
    channel a * 6 + 5 stays zero weights, bias 20. A file of the cfg's own heads and our .pt
    have nothing to start from."""
    coco = coco_like_weights(tmp_path / "coco.weights")
    m = build_model(CFG)
    said = load_head_rows(m, load_darknet_weights(m, tmp_path / "coco.weights"))
    assert said == (
        "heads 15 (85 filters an anchor in the file), 22 (85 filters an anchor in the file): "
        "box and objectness filters from the file, class filters initialised"
    )
    for i in (15, 22):
        ours, theirs = m.module_list[i].Conv2d, coco.module_list[i].Conv2d
        for a in range(3):
            for k in range(5):
                assert torch.equal(ours.weight[a * 6 + k], theirs.weight[a * 85 + k]), (i, a, k)
                assert ours.bias[a * 6 + k] == theirs.bias[a * 85 + k], (i, a, k)
            assert torch.all(ours.weight[a * 6 + 5] == 0) and ours.bias[a * 6 + 5] == 20.0
    assert torch.equal(m.module_list[15].Conv2d.bias[8], coco.module_list[15].Conv2d.bias[87])
    save_darknet_weights(m, tmp_path / "one.weights")
    one = build_model(CFG)
    assert load_head_rows(one, load_darknet_weights(one, tmp_path / "one.weights")) is None
    torch.save({"model": m.state_dict()}, tmp_path / "ours.pt")
    ours = build_model(CFG)
    assert load_head_rows(ours, load_weights_into(ours, tmp_path / "ours.pt")) is None


def test_the_real_coco_weights_transfer_skips_the_heads():
    """The real 80-class yolov3-tiny.weights of ../shared: the same transfer; the first conv's
    BN beta is the file's first 16 floats, and layer 14's weights the last body floats before
    the first 255-filter head."""
    weights = require_shared(WEIGHTS)
    m = build_model(CFG)
    report = load_darknet_weights(m, weights)
    assert report.loaded == [0, 2, 4, 6, 8, 10, 12, 13, 14, 18, 21]
    assert report.skipped == [15, 22] and report.source_out_channels == {15: 255, 22: 255}
    values = read_weights(weights).values
    assert np.array_equal(m.module_list[0].BatchNorm2d.bias.detach().numpy(), values[:16])
    w14 = m.module_list[14].Conv2d.weight.detach().numpy().ravel()
    head = 255 * 512 + 255
    end_of_14 = len(values) - (
        head + 4 * 128 + 128 * 256 + (4 * 256 + 256 * 384 * 9) + 255 * 256 + 255
    )
    assert np.array_equal(w14, values[end_of_14 - w14.size : end_of_14])


def test_truncated_file_loads_what_it_holds(tmp_path):
    """A conv.15-style file (layers 0-14 only) fills those and reports the heads absent."""
    src = build_model(CFG)
    arrays = []
    for i in (0, 2, 4, 6, 8, 10, 12, 13, 14):
        module = src.module_list[i]
        bn, conv = module.BatchNorm2d, module.Conv2d
        arrays += [
            t.detach().numpy().ravel()
            for t in (bn.bias, bn.weight, bn.running_mean, bn.running_var, conv.weight)
        ]
    write_weights(tmp_path / "conv.15", arrays)
    report = load_darknet_weights(build_model(CFG), tmp_path / "conv.15")
    assert report.loaded == [0, 2, 4, 6, 8, 10, 12, 13, 14]
    assert report.absent == [15, 18, 21, 22]


def test_wrong_size_is_refused(tmp_path):
    write_weights(tmp_path / "bad.weights", [np.zeros(12345, np.float32)])
    m = build_model(CFG)
    with pytest.raises(FormatError, match=r"bad\.weights: 12345 float32 values"):
        load_darknet_weights(m, tmp_path / "bad.weights")


def test_load_weights_into_reads_checkpoints_and_darknet_files(tmp_path):
    """Our .pt (EMA preferred over 'model') fills every tensor; the COCO .weights says which
    heads it skipped; a missing file is named."""
    torch.manual_seed(3)
    src, other = build_model(CFG), build_model(CFG)
    torch.save({"ema": src.state_dict(), "model": other.state_dict()}, tmp_path / "c.pt")
    dst = build_model(CFG)
    assert load_weights_into(dst, tmp_path / "c.pt").summary() == "all 70 tensors"
    assert torch.equal(dst.module_list[0].Conv2d.weight, src.module_list[0].Conv2d.weight)
    coco_like_weights(tmp_path / "coco.weights")
    report = load_weights_into(build_model(CFG), tmp_path / "coco.weights")
    assert "skipped by shape: 15" in report.summary()
    with pytest.raises(FormatError, match=r"nope\.pt: weights file not found"):
        load_weights_into(dst, tmp_path / "nope.pt")
