"""The schedule: cosine LR, EMA decay, warm-up and EMA bounds on short runs, optimiser groups,
when mosaic stops; values worked by hand."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from vswarm_train.augment import AugmentConfig
from vswarm_train.darknet import build_model
from vswarm_train.schedule import (
    ModelEMA,
    accumulation,
    cosine_lr_factor,
    ema_settings,
    get_lr,
    get_momentum,
    group,
    heads_only,
    make_optimizer,
    mosaic_at,
    set_schedule,
    warmup_iterations,
)
from vswarm_train.train import Hyp

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"


def test_cosine_schedule_of_the_paper():
    """lr0 0.01, final 0.0005 (f = 0.05), 77 epochs: the issue's table of values."""
    lrs = [0.01 * cosine_lr_factor(e, 77, 0.05) for e in (0, 19, 38, 57, 76)]
    assert lrs == pytest.approx([0.01, 0.00864, 0.00535, 0.00200, 0.000504], abs=6e-6)


def test_ema_decay_hand_worked():
    """d(u) = 0.9999 (1 - exp(-u / 2000)): u = 2000 gives 0.9999 (1 - 1/e) = 0.63206."""
    ema = ModelEMA(torch.nn.Linear(2, 2), 0.9999, 2000)
    assert ema.decay_at(2000) == pytest.approx(0.9999 * (1 - math.exp(-1)))
    assert ema.decay_at(0) == 0.0


def test_short_runs_bound_warmup_and_ema():
    """The paper's run (9,891 images, batch 64, 77 epochs: 11,935 updates) keeps ramp 2000 and
    its 500-iteration warm-up; a 10-epoch run of 2 batches gets a warm-up of 2 iterations (10 %
    of the run) and an EMA averaging over at most 5 % of its updates (floor: 2)."""
    hyp = Hyp()
    paper_updates = math.ceil(9891 / 64) * 77
    ramp, max_decay = ema_settings(hyp, paper_updates)
    assert ramp == 2000 and 1 / (1 - max_decay) == pytest.approx(0.05 * paper_updates)
    assert warmup_iterations(hyp, 155, 77) == 500
    assert warmup_iterations(hyp, 2, 10) == 2
    ramp, max_decay = ema_settings(hyp, 20)
    assert ramp == pytest.approx(3.4) and max_decay == 0.5  # a window of 2 updates, the floor


def test_optimizer_groups():
    """Weight decay on conv weights only; BN weights and all biases without."""
    model = build_model(CFG)
    opt = make_optimizer(model, Hyp())
    assert [g["name"] for g in opt.param_groups] == ["bn", "weights", "biases"]
    bn, conv, bias = (g["params"] for g in opt.param_groups)
    assert [g["weight_decay"] for g in opt.param_groups] == [0, 5e-4, 0]
    assert len(conv) == 13 and len(bias) == 11 * 1 + 2 and len(bn) == 11
    assert opt.defaults["nesterov"] and opt.defaults["momentum"] == 0.937


def test_adamw_keeps_the_groups():
    """AdamW (Ultralytics' pick for short runs): beta1 is `momentum`; decay as with SGD, on conv
    weights only."""
    opt = make_optimizer(build_model(CFG), Hyp(optimizer="adamw", lr0=0.002, momentum=0.9))
    assert isinstance(opt, torch.optim.AdamW)
    assert [g["weight_decay"] for g in opt.param_groups] == [0, 5e-4, 0]
    assert opt.defaults["betas"] == (0.9, 0.999) and opt.defaults["lr"] == 0.002


def test_close_mosaic_turns_mosaic_off_for_the_last_epochs():
    """close_mosaic 3 of 10 epochs: mosaic in epochs 0..6, whole frames in 7..9; never with
    mosaic off; the other augmentation settings untouched."""
    augment = AugmentConfig(brightness=0.2, close_mosaic=3)
    on = [mosaic_at(augment, e, 10).mosaic for e in range(10)]
    assert on == [True] * 7 + [False] * 3
    off = AugmentConfig(mosaic=False)
    assert not any(mosaic_at(off, e, 10).mosaic for e in range(10))
    assert mosaic_at(augment, 9, 10).brightness == 0.2


def test_learning_rate_of_an_iteration_hand_worked():
    """The paper's settings (lr0 0.01, lrf 0.05, warm-up from 0.1 for the biases, from 0 for
    the rest), 10 epochs, ``warmed`` the share of the warm-up done (iterations / warm-up
    iterations). Half-way (0.5) in epoch 0: the cosine at 0.01: weights 0.005, biases 0.1 +
    0.5 (0.01 - 0.1) = 0.055. At 1: the warm-up's end, both 0.01. Past it (3.0) in epoch 5:
    lr0 (0.05 + 0.95 (1 + cos(pi/2)) / 2) = 0.01 x 0.525 = 0.00525 for every group. SGD
    momentum: 0.9 + 0.5 (0.937 - 0.9) = 0.9185 half-way, 0.937 from the end of the warm-up on;
    accumulation of 64 / 16 rises from 1 to 4 (1 + 0.5 x 3 = 2.5, rounded to 2: Python rounds
    halves to even). On a time budget the cosine's position is the budget's share spent
    (E = 1): half of it spent is the same 0.00525."""
    hyp = Hyp()
    assert get_lr("weights", 0.5, 0, 10, hyp) == pytest.approx(0.005)
    assert get_lr("biases", 0.5, 0, 10, hyp) == pytest.approx(0.055)
    assert get_lr("bn", 1.0, 0, 10, hyp) == pytest.approx(0.01)
    assert get_lr("biases", 1.0, 0, 10, hyp) == pytest.approx(0.01)
    for name in ("bn", "weights", "biases"):
        assert get_lr(name, 3.0, 5, 10, hyp) == pytest.approx(0.00525)
        assert get_lr(name, 3.0, 0.5, 1.0, hyp) == pytest.approx(0.00525)
    assert get_momentum(0.5, hyp) == pytest.approx(0.9185)
    assert get_momentum(5.0, hyp) == pytest.approx(0.937)
    assert [accumulation(w, 64, 16) for w in (0, 0.5, 1, 9)] == [1, 2, 4, 4]
    opt = make_optimizer(build_model(CFG), hyp)
    set_schedule(opt, 0.5, 0, 10, hyp)
    assert [g["lr"] for g in opt.param_groups] == pytest.approx([0.005, 0.005, 0.055])
    assert group(opt, "biases")["momentum"] == pytest.approx(0.9185)


def test_heads_first_is_a_share_of_the_run():
    """heads_first 0.2 of 10 epochs: epochs 0 and 1 (0.0, 0.1 of the run) train the heads only,
    epoch 2 (0.2, not under 0.2) everything; on a time budget (E = 1) the clock's share decides:
    0.19 of it spent, heads only, 0.21 all. 0, the paper's, never holds the body."""
    hyp = Hyp(heads_first=0.2)
    assert [heads_only(e, 10, hyp) for e in range(4)] == [True, True, False, False]
    assert (heads_only(0.19, 1.0, hyp), heads_only(0.21, 1.0, hyp)) == (True, False)
    assert not heads_only(0, 10, Hyp())


def test_body_parameters_leave_out_the_heads():
    """YOLOv3-tiny has two heads (the 1x1 convolutions before [yolo] layers 16 and 23), each a
    weight and a bias: the body holds every other parameter."""
    model = build_model(CFG)
    body = {id(p) for p in model.body_parameters()}
    heads = [p for i in model.head_indices() for p in model.module_list[i].parameters()]
    assert len(heads) == 4 and not any(id(p) in body for p in heads)
    assert len(body) == len(list(model.parameters())) - 4
