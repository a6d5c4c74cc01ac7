"""YOLOv3-tiny from the cfg: the flight stack's state-dict names, shapes and count, decode, fuse."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from vswarm_train.darknet import build_model
from vswarm_train.model import count_parameters, decode, flops_per_image, output_rows

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"
BN_LAYERS = (0, 2, 4, 6, 8, 10, 12, 13, 14, 18, 21)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(CFG)


def test_state_dict_is_the_flight_stacks(model):
    """Reference §7: 70 keys, conv+BN names for the 11 BN layers, weight+bias for heads 15, 22."""
    sd = model.state_dict()
    expected = []
    for n in BN_LAYERS:
        expected.append(f"module_list.{n}.Conv2d.weight")
        expected += [
            f"module_list.{n}.BatchNorm2d.{k}"
            for k in ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
        ]
    expected += [f"module_list.{n}.Conv2d.{k}" for n in (15, 22) for k in ("weight", "bias")]
    assert sorted(sd) == sorted(expected) and len(sd) == 70
    assert sd["module_list.0.Conv2d.weight"].shape == (16, 3, 3, 3)
    assert sd["module_list.13.Conv2d.weight"].shape == (256, 1024, 1, 1)
    assert sd["module_list.21.Conv2d.weight"].shape == (256, 384, 3, 3)
    assert sd["module_list.15.Conv2d.weight"].shape == (18, 512, 1, 1)
    assert sd["module_list.22.Conv2d.bias"].shape == (18,)
    assert sd["module_list.0.BatchNorm2d.num_batches_tracked"].dtype == torch.int64
    assert count_parameters(model) == 8_669_876
    bn = model.module_list[0].BatchNorm2d
    assert bn.momentum == 0.03 and bn.eps == 1e-4


def test_output_layout_and_scores(model):
    """2880 rows at 384x512 = 3 * (12*16 + 24*32); class probability 1, objectness ~0.011."""
    model.eval()
    with torch.no_grad():
        out = model(torch.rand(2, 3, 384, 512))
    assert out.shape == (2, 2880, 6) and output_rows(model, 384, 512) == 2880
    assert torch.all(out[..., 5] == 1.0)
    assert torch.allclose(out[..., 4].mean(), torch.sigmoid(torch.tensor(-4.5)), atol=0.02)
    model.train()
    heads = model(torch.rand(1, 3, 384, 512))
    assert [tuple(h.shape) for h in heads] == [(1, 3, 12, 16, 6), (1, 3, 24, 32, 6)]


def test_flops_match_reference(model):
    assert flops_per_image(model, 384, 512) / 1e9 == pytest.approx(6.18, abs=0.01)
    assert flops_per_image(model, 416, 416) / 1e9 == pytest.approx(5.44, abs=0.01)


def test_decode_hand_worked():
    """Cell (row 1, column 2), stride 16, anchor (10, 14): zero logits give centre
    ((0.5 + 2) * 16, (0.5 + 1) * 16) = (40, 24), size (10, 14), obj and cls 0.5."""
    p = torch.zeros(1, 1, 3, 4, 6)
    out = decode(p, torch.tensor([[10.0, 14.0]]), 16)
    assert out[0, 0, 1, 2].tolist() == pytest.approx([40, 24, 10, 14, 0.5, 0.5])
    p[0, 0, 1, 2, 2] = torch.log(torch.tensor(2.0))  # tw = ln 2 doubles the width
    assert decode(p, torch.tensor([[10.0, 14.0]]), 16)[0, 0, 1, 2, 2] == pytest.approx(20)


def test_fuse_keeps_outputs():
    torch.manual_seed(1)
    m = build_model(CFG)
    for mod in m.modules():  # non-trivial BN statistics
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
            mod.bias.data.uniform_(-0.2, 0.2)
    m.eval()
    x = torch.rand(1, 3, 128, 160)
    with torch.no_grad():
        before = m(x)
        after = m.fuse()(x)
    assert not any(isinstance(mod, torch.nn.BatchNorm2d) for mod in m.modules())
    assert torch.allclose(before, after, rtol=1e-4, atol=1e-3)
