"""`vswarm train --time`: the budget's arithmetic by hand, the schedule on its clock, a run that
stops on time with its weights written, and the CLI's recipe choice from what the time affords."""

from __future__ import annotations

import csv
import time

import pytest
from typer.testing import CliRunner

from vswarm_train import cli
from vswarm_train.budget import TimeBudget, affordable_epochs, planned_epochs
from vswarm_train.errors import SettingsError
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import Hyp, Plan, TrainConfig, TrainResult, train


def _budget(seconds: float, spent: float, reserve: float = 0.0) -> TimeBudget:
    return TimeBudget(seconds, spent=spent, reserve=reserve, started=time.monotonic())


def test_budget_arithmetic_hand_worked():
    """20 min = 1200 s, 30 s reserved for the last validation, 300 s spent on 2 epochs of
    150 s: 2 + (1200 - 30 - 300) / 150 = 7.8 epochs, which the loop runs as 8 (the clock cuts
    the last); with the time up, at least one epoch more than those done. Progress is the
    share of the training time used: 585 of 1170 s = 0.5."""
    assert affordable_epochs(_budget(1200, 300, 30), 150, 2) == pytest.approx(7.8, abs=1e-3)
    assert planned_epochs(7.8, 2) == 8
    assert planned_epochs(8.0, 2) == 8
    assert planned_epochs(0.3, 0) == 1
    assert planned_epochs(2.5, 3) == 4
    assert affordable_epochs(_budget(100, 150), 10, 3) == 3  # over: nothing more
    half = _budget(1200, 585, 30)
    assert half.progress() == pytest.approx(0.5, abs=1e-3) and not half.over()
    assert _budget(1200, 1170, 30).over()


def test_the_schedule_runs_on_the_budgets_clock():
    """On a time budget the cosine's position is (share spent, 1), and the warm-up ends after
    its iterations or ``warmup_max_fraction`` (0.1) of the budget, whichever comes first: at
    5 % spent and 10 of 100 warm-up iterations it is half done (0.05 / 0.1 = 0.5 > 0.1)."""
    hyp = Hyp()
    budget = _budget(1000, 50)
    plan = Plan(hyp, 10, 100, 16, 128, None, budget=budget)
    assert plan.position(3) == pytest.approx((0.05, 1.0), abs=1e-3)
    assert plan.warmed(10) == pytest.approx(0.5, abs=1e-3)
    assert plan.warmed(80) == pytest.approx(0.8)
    by_epochs = Plan(hyp, 10, 100, 16, 128, None)
    assert by_epochs.position(3) == (3, 10) and by_epochs.warmed(10) == pytest.approx(0.1)


def test_a_run_for_a_time_stops_on_time_with_its_weights(tmp_path):
    """30 s on a tiny set (3 batches an epoch): several epochs fit, the run plans and re-plans
    them from its speed, stops on the clock (well before the 77 epochs it was not asked for),
    validates and saves as a last epoch does, and the learning rate has passed the cosine's
    half-way value (0.00525 at half the budget; by epochs, its fifth epoch of 77 would be at
    0.0099). The hyperparameters come from a function of the epochs the probe found affordable,
    as --recipe auto's do: it is called once, with those epochs, and the speed probed once."""
    data = write_dataset(tmp_path / "ds", 10, 2, FlightConfig(width=160, height=120))
    cfg = TrainConfig(data=data, time=0.5, batch=4, img=128, workers=0, project=tmp_path, name="t")
    lines: list[str] = []
    t0 = time.monotonic()
    asked: list[float] = []
    result = train(cfg, lambda epochs: asked.append(epochs) or Hyp(), log=lines.append)
    wall = time.monotonic() - t0
    assert wall < 30 + 15, wall  # 30 s, then one batch, the last validation and the saves
    probes = [line for line in lines if line.startswith("time 0.5 min: ")]
    assert len(probes) == 1, lines
    assert len(asked) == 1 and f"about {asked[0]:.1f} epochs" in probes[0]
    with (result.run_dir / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert 2 <= len(rows) < 77
    assert rows[-1]["val/AP50"] != ""  # the last epoch validated
    assert float(rows[-1]["lr"]) < 0.00525
    for name in ("best.pt", "last.pt"):
        assert (result.run_dir / "weights" / name).exists()


def test_time_must_be_positive():
    with pytest.raises(SettingsError, match="time must be positive minutes, got 0"):
        TrainConfig(data="d.yaml", time=0)


def test_cli_time_reaches_the_run_and_auto_reasons_from_what_it_affords(monkeypatch, tmp_path):
    """--time reaches TrainConfig; with --recipe auto the library receives a function of the
    epochs that its own speed probe finds the time affords (no probe of the CLI's own, outside
    the budget): given 400 epochs (8 images x 400 / 64 = 50 updates) it picks and says scratch.
    With --epochs the library receives the hyperparameters themselves."""
    data = write_dataset(tmp_path / "ds", 10, 0, FlightConfig(width=160, height=120))
    seen = {}
    monkeypatch.setattr(
        cli, "train_run", lambda c, h, **k: seen.update(c=c, h=h) or TrainResult(None, {})
    )
    result = CliRunner().invoke(cli.app, ["train", "--data", str(data), "--time", "20"])
    assert result.exit_code == 0, result.output
    assert seen["c"].time == 20 and callable(seen["h"])
    assert "recipe auto" not in result.output  # not chosen before the run knows its epochs
    assert seen["h"](400.0) == Hyp.load(cli.recipe_file("scratch"))
    result = CliRunner().invoke(cli.app, ["train", "--data", str(data), "--epochs", "400"])
    assert result.exit_code == 0 and isinstance(seen["h"], Hyp)
    result = CliRunner().invoke(cli.app, ["train", "--data", str(data), "--time", "-1"])
    assert result.exit_code == 1 and "time must be positive minutes, got -1" in result.output


def test_cli_auto_on_a_time_says_what_it_chose(monkeypatch, tmp_path):
    """The recipe's reason is printed when the run resolves it (400 epochs here)."""
    data = write_dataset(tmp_path / "ds", 10, 0, FlightConfig(width=160, height=120))
    monkeypatch.setattr(cli, "train_run", lambda c, h, **k: h(400.0) and TrainResult(None, {}))
    result = CliRunner().invoke(cli.app, ["train", "--data", str(data), "--time", "20"])
    assert result.exit_code == 0, result.output
    assert "recipe auto -> scratch: 8 images x 400 epochs = 50 updates" in result.output
