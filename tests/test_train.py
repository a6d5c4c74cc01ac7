"""Training: the recipe files, checkpoints and resume, the run folder, and an overfit run."""

from __future__ import annotations

import csv
import signal
from pathlib import Path

import pytest
import torch
import yaml

from vswarm_train.checkpoints import load_checkpoint
from vswarm_train.darknet import build_model
from vswarm_train.data import YoloDataset, collate, load_split, to_input
from vswarm_train.evaluate import evaluate
from vswarm_train.loss import YoloLoss, compute_loss
from vswarm_train.schedule import make_optimizer
from vswarm_train.synth import FlightConfig, write_dataset
from vswarm_train.train import Hyp, Plan, TrainConfig, train, train_one_epoch

CFG = Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg"
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
HYP = CONFIGS / "paper.yaml"


def test_recipe_files_hold_every_field():
    """paper.yaml carries the defaults (the paper's values); short.yaml sets every field too,
    so neither depends on the other or on the dataclass for a value."""
    assert Hyp.load(HYP) == Hyp()
    for name in ("paper", "short"):
        doc = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
        assert set(doc) == set(Hyp().__dict__), name
    short = Hyp.load(CONFIGS / "short.yaml")
    assert (short.optimizer, short.obj_target, short.multiscale) == ("adamw", "one", False)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny")
    return write_dataset(
        root, 10, 2, FlightConfig(width=160, height=120, min_range=1.5, max_range=3)
    )


def _cfg(data, tmp, name, epochs=2, **kw):
    return TrainConfig(
        data=data,
        epochs=epochs,
        batch=4,
        img=128,
        workers=0,
        project=tmp,
        name=name,
        **kw,
    )


@pytest.mark.parametrize(
    "hyp",
    [Hyp(warmup_iterations=2), Hyp(warmup_iterations=2, optimizer="adamw", close_mosaic=2)],
    ids=["paper", "adamw-close-mosaic"],
)
def test_resume_equals_uninterrupted(tiny_data, tmp_path, hyp):
    """Run A: 3 epochs straight. Run B: the same, stopped after epoch 1 (SIGINT between epochs),
    then resumed from a bare config, as `vswarm train --resume RUN` does: the run's own data,
    epochs, batch, size and hyperparameters come from its args.yaml and hyp.yaml. Same
    results.csv rows (but for time) and the same final weights; with AdamW's moments, and with
    mosaic closed from the resumed epoch on."""
    a = train(_cfg(tiny_data, tmp_path, "a", epochs=3), hyp)

    def stop_after_first(message: str) -> None:
        if message.startswith("epoch 1/"):
            signal.raise_signal(signal.SIGINT)

    b = train(_cfg(tiny_data, tmp_path, "b", epochs=3), hyp, log=stop_after_first)
    assert b.last_epoch["epoch"] == 0
    assert load_checkpoint(b.run_dir / "weights" / "last.pt")["epoch"] == 0
    c = train(TrainConfig(resume=b.run_dir, workers=0))
    assert c.run_dir == b.run_dir

    def rows(run):
        with open(run.run_dir / "results.csv") as f:
            return [{k: v for k, v in r.items() if k != "time"} for r in csv.DictReader(f)]

    ra, rc = rows(a), rows(c)
    assert [r["epoch"] for r in rc] == ["0", "1", "2"]
    for x, y in zip(ra, rc, strict=True):
        for k in x:
            assert float(x[k] or 0) == pytest.approx(float(y[k] or 0), rel=1e-4, abs=1e-6), k
    wa = load_checkpoint(a.run_dir / "weights" / "last.pt")
    wc = load_checkpoint(c.run_dir / "weights" / "last.pt")
    assert wa["ema_updates"] == wc["ema_updates"] and wa["iteration"] == wc["iteration"]
    for k, v in wa["ema"].items():
        assert torch.allclose(v.float(), wc["ema"][k].float(), atol=1e-5), k


def test_resume_reads_a_run_written_before_the_box_loss_was_renamed(tiny_data, tmp_path):
    """A run from before "giou" became "box": its checkpoint's hyp has `giou`, its hyp.yaml
    too, its results.csv the column train/giou_loss, its optimiser groups no names. Resumed, it
    trains on with its own box gain (2.5, not the default 3.54) and rewrites results.csv with
    train/box_loss, the old epoch's value kept under the new name."""
    stopped = _cfg(tiny_data, tmp_path, "old", epochs=2)

    def stop_after_first(message: str) -> None:
        if message.startswith("epoch 1/"):
            signal.raise_signal(signal.SIGINT)

    run = train(stopped, Hyp(warmup_iterations=2, box=2.5), log=stop_after_first).run_dir
    last = run / "weights" / "last.pt"
    state = load_checkpoint(last)
    state["hyp"]["giou"] = state["hyp"].pop("box")
    for g in state["optimizer"]["param_groups"]:
        del g["name"]
    state["scheduler"] = {"last_epoch": 1}  # written then, read no more
    torch.save(state, last)
    (run / "weights" / "last.prev.pt").unlink(missing_ok=True)
    doc = yaml.safe_load((run / "hyp.yaml").read_text())
    doc["giou"] = doc.pop("box")
    (run / "hyp.yaml").write_text(yaml.safe_dump(doc))
    results = run / "results.csv"
    old_box = next(csv.DictReader(results.open()))["train/box_loss"]
    results.write_text(results.read_text().replace("train/box_loss", "train/giou_loss"))
    assert Hyp.load(run / "hyp.yaml").box == 2.5
    done = train(TrainConfig(resume=run, workers=0))
    assert done.last_epoch["epoch"] == 1
    assert load_checkpoint(last)["hyp"]["box"] == 2.5
    rows = list(csv.DictReader(results.open()))
    assert [r["epoch"] for r in rows] == ["0", "1"]
    assert rows[0]["train/box_loss"] == old_box and "train/giou_loss" not in rows[0]


@pytest.mark.parametrize(("target", "ratios"), [("giou", [0, 0.5, 1, 1]), ("one", [0] * 4)])
def test_objectness_target_giou_ramps_in_and_one_stays(
    tiny_data, tmp_path, monkeypatch, target, ratios
):
    """Two epochs of two batches (8 images, batch 4) with a 2-batch warm-up: the GIoU target's
    share is ni / 2 at batch ni = 0, 1, 2, 3: 0, 0.5, 1, 1; with obj_target "one" it is 0
    throughout, so positives aim at objectness 1."""
    import vswarm_train.loss as loss_module

    seen = []

    def recording(heads, layer_targets, cfg, giou_ratio, obj_balance):
        seen.append(giou_ratio)
        return compute_loss(heads, layer_targets, cfg, giou_ratio, obj_balance)

    monkeypatch.setattr(loss_module, "compute_loss", recording)
    hyp = Hyp(warmup_iterations=2, warmup_epochs=0, warmup_max_fraction=1.0, obj_target=target)
    train(_cfg(tiny_data, tmp_path, target, epochs=2), hyp)
    assert seen == ratios


def test_resume_from_another_directory(tiny_data, tmp_path, monkeypatch):
    """A run started with a dataset path relative to the working directory resumes from any
    other: args.yaml records absolute paths (it recorded `data.yaml` as given, which a resume
    from elsewhere could not find)."""
    monkeypatch.chdir(tiny_data.parent)

    def stop_after_first(message: str) -> None:
        if message.startswith("epoch 1/"):
            signal.raise_signal(signal.SIGINT)

    cfg = _cfg(Path(tiny_data.name), tmp_path, "rel", epochs=2)
    run = train(cfg, Hyp(warmup_iterations=2), log=stop_after_first).run_dir
    assert yaml.safe_load((run / "args.yaml").read_text())["data"] == str(tiny_data.resolve())
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    done = train(TrainConfig(resume=run.resolve(), workers=0))
    assert done.last_epoch["epoch"] == 1 and done.run_dir == run.resolve()


def test_run_folder_layout(tiny_data, tmp_path):
    r = train(_cfg(tiny_data, tmp_path, "exp", epochs=1), Hyp())
    run = r.run_dir
    for f in (
        "args.yaml",
        "hyp.yaml",
        "results.csv",
        "weights/last.pt",
        "weights/best.pt",
        "train_batch0.jpg",
        "results.png",
        "labels.png",
    ):
        assert (run / f).exists(), f
    again = train(_cfg(tiny_data, tmp_path, "exp", epochs=1), Hyp())
    assert again.run_dir.name == "exp2"  # never overwrites a run
    state = torch.load(run / "weights" / "last.pt", weights_only=True)
    assert len(state["ema"]) == 70


def test_overfit_a_handful_of_images(tmp_path):
    """Seven synthetic images, 100 optimiser steps without augmentation: AP@0.5 >= 0.9 on the
    same images, proof that loss, target assignment and decode agree.

    BatchNorm's running statistics (momentum 0.03) trail weights that change this fast on seven
    images, so before scoring they are recomputed on those images (one pass in train mode
    under no_grad); on a real run they keep up by themselves."""
    data = write_dataset(
        tmp_path / "ovf",
        8,
        1,
        FlightConfig(width=320, height=240, min_range=1.5, max_range=4.0),
        val_fraction=0.0,
    )
    doc = yaml.safe_load(data.read_text())
    doc["val"] = doc["train"]
    data.write_text(yaml.safe_dump(doc))
    hyp = Hyp(
        mosaic=False,
        flip_lr=0.0,
        brightness=0.0,
        multiscale=False,
        nominal_batch=8,
        warmup_iterations=10,
        warmup_epochs=0,
    )
    r = train(
        TrainConfig(
            data=data,
            epochs=100,
            batch=8,
            img=320,
            workers=0,
            project=tmp_path,
            name="ovf",
            val_every=1000,
        ),
        hyp,
    )
    model = build_model(CFG)
    model.load_state_dict(load_checkpoint(r.run_dir / "weights" / "last.pt")["ema"])
    ds = YoloDataset(load_split(data, "val"), 320, None)
    loader = torch.utils.data.DataLoader(ds, batch_size=8, collate_fn=collate)
    images, _, _, _ = next(iter(loader))
    for bn in (m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        bn.reset_running_stats()
        bn.momentum = None  # a plain average of the batches below
    model.train()
    with torch.no_grad():
        model(to_input(images, "cpu"))
    assert evaluate(model, loader, "cpu").ap50 >= 0.9


def test_ddp_two_cpu_processes(tiny_data, tmp_path):
    """torchrun with 2 gloo processes, one epoch of a global batch of 4: the checkpoint loads
    with weights_only, and the epoch's box loss is close to the single-process run's."""
    import subprocess
    import sys

    torchrun = Path(sys.executable).parent / "torchrun"
    args = [
        "train",
        "--data",
        str(tiny_data),
        "--epochs",
        "1",
        "--batch",
        "4",
        "--img",
        "128",
        "--workers",
        "0",
        "--recipe",
        "paper",  # the single-process run below trains with Hyp(), the paper's
        "--exist-ok",
    ]
    done = subprocess.run(
        [str(torchrun), "--nproc-per-node", "2", "-m", "vswarm_train", *args, "--name", "ddp"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "runs" / "train" / "ddp"
    state = load_checkpoint(run / "weights" / "last.pt")
    assert state["epoch"] == 0 and len(state["ema"]) == 70
    with open(run / "results.csv") as f:
        ddp_box = float(next(csv.DictReader(f))["train/box_loss"])
    single = train(_cfg(tiny_data, tmp_path, "single", epochs=1), Hyp())
    assert ddp_box == pytest.approx(single.last_epoch["train/box_loss"], rel=0.15)


def test_a_background_share_repeats_the_training_split_only(three_drones_and_a_background):
    """3 drone frames and 1 background, share 0.5: ceil(0.5 x 3 / (0.5 x 1)) = 3 showings of
    the background, 3 of 6 images; validation keeps its 4. The run says so."""
    from vswarm_train.train import load_splits

    data = three_drones_and_a_background
    lines = []
    train_split, val_split = load_splits(
        TrainConfig(data=data, background_share=0.5), 1, lines.append
    )
    assert len(train_split.images) == 6 and len(val_split.images) == 4
    assert train_split.images.count(data.parent / "images" / "f" / "3.png") == 3
    assert lines == [
        "background share 0.5: 1 background images of 4, each 3 times an epoch: 3 of 6 (0.500)"
    ]
    train_split, _ = load_splits(TrainConfig(data=data), 1, lines.append)
    assert len(train_split.images) == 4 and len(lines) == 1  # the default 0: each once, silent


@pytest.mark.parametrize("share", [1.0, -0.1])
def test_a_background_share_outside_zero_to_one_is_refused(share):
    with pytest.raises(ValueError, match=rf"background_share must lie in \[0, 1\), got {share}"):
        TrainConfig(data=Path("d.yaml"), background_share=share)


def test_heads_first_holds_the_body_still_then_lets_it_learn(tiny_data):
    """heads_first 0.5 of a 2-epoch run: through epoch 0 (0 / 2 < 0.5) only the two heads'
    convolutions step and every body parameter keeps its starting value exactly; in epoch 1
    (1 / 2, not under 0.5) the body steps too. AdamW, an update every batch, a 1-batch warm-up
    (the first step moves only the biases, the rest from the second on)."""
    hyp = Hyp(heads_first=0.5, optimizer="adamw", lr0=0.002, nominal_batch=4, multiscale=False)
    model = build_model(CFG)
    loader = torch.utils.data.DataLoader(
        YoloDataset(load_split(tiny_data, "train"), 128, hyp), batch_size=4, collate_fn=collate
    )
    assert len(loader) >= 2
    plan = Plan(hyp, epochs=2, warmup=1, batch=4, size=128, device=torch.device("cpu"))
    optimizer, loss_fn = make_optimizer(model, hyp), YoloLoss(model, hyp)
    heads = [p for i in model.head_indices() for p in model.module_list[i].parameters()]

    def values(params):
        return [p.detach().clone() for p in params]

    body0, heads0 = values(model.body_parameters()), values(heads)
    done = train_one_epoch(model, loss_fn, optimizer, loader, 0, 0, plan)["iteration"]
    body1 = values(model.body_parameters())
    assert all(torch.equal(a, b) for a, b in zip(body0, body1, strict=True))
    assert not any(torch.equal(a, b) for a, b in zip(heads0, values(heads), strict=True))
    train_one_epoch(model, loss_fn, optimizer, loader, 1, done, plan)
    moved = [not torch.equal(a, b) for a, b in zip(body1, model.body_parameters(), strict=True)]
    assert sum(moved) > len(moved) / 2


def test_validation_scores_the_pixels_the_flight_stack_sees(tiny_data, tmp_path, monkeypatch):
    """Training picks best.pt and the confidence `vswarm export` recommends (best F1) on its
    validation, so that validation must see each frame as `vswarm eval` and the flight stack
    do: stretched to the input of the long side (`sizes.fit_long_side`), bilinear
    (`sizes.flight_input`), not letterboxed with INTER_AREA. tiny_data's 160x120 frames at
    --img 128 are resized by 0.8 to 128x96 either way, so only the resampling differs (by up
    to 18 grey levels here: enough to move low-confidence scores)."""
    import numpy as np

    from vswarm_train import train as train_module
    from vswarm_train.data import read_gray
    from vswarm_train.sizes import fit_long_side, flight_input

    seen = []

    def recording(model, loader, device, *args, **kwargs):
        seen.extend(loader.dataset[i] for i in range(len(loader.dataset)))
        return evaluate(model, loader, device, *args, **kwargs)

    monkeypatch.setattr(train_module, "evaluate", recording)
    train(_cfg(tiny_data, tmp_path, "flown", epochs=1), Hyp(warmup_iterations=2))
    split = load_split(tiny_data, "val")
    assert len(seen) == len(split.images) > 0
    for (image, _, path, shape), expected in zip(seen, split.images, strict=True):
        original = read_gray(expected)
        width, height = fit_long_side(128, original.shape[1], original.shape[0])
        assert path == str(expected) and tuple(shape) == original.shape
        np.testing.assert_array_equal(image, flight_input(original, width, height))


def test_a_loss_gone_nan_names_the_epoch_as_the_log_counts_them(tiny_data, tmp_path, monkeypatch):
    """Two epochs of two batches (8 images, batch 4); the loss turns NaN at the second epoch's
    first batch. The log had printed "epoch 1/2" for the epoch before, so the error names
    "epoch 2/2, batch 1/2" as the log and the progress bar count (from 1), not the loop's
    0-based epoch 1 and iteration 2, and says what to try."""
    import vswarm_train.loss as loss_module

    calls = []

    def nan_at_third(heads, layer_targets, cfg, giou_ratio, obj_balance):
        parts = compute_loss(heads, layer_targets, cfg, giou_ratio, obj_balance)
        calls.append(1)
        if len(calls) == 3:
            parts.total = parts.total * float("nan")
        return parts

    monkeypatch.setattr(loss_module, "compute_loss", nan_at_third)
    lines = []
    with pytest.raises(FloatingPointError) as e:
        train(
            _cfg(tiny_data, tmp_path, "nan", epochs=2), Hyp(warmup_iterations=2), log=lines.append
        )
    assert any(line.startswith("epoch 1/2 ") for line in lines)
    assert str(e.value).startswith("epoch 2/2, batch 1/2: loss is nan")
    assert "lr0" in str(e.value)


@pytest.mark.parametrize("from_weights", [True, False])
def test_heads_from_weights_starts_the_heads_from_the_coco_files(
    tiny_data, tmp_path, monkeypatch, from_weights
):
    """From an 80-class Darknet file: with heads_from_weights the first batch meets head 15
    whose anchor-0 box and objectness filters are the file's (channels 0-4 = the file's 0-4,
    test_darknet has the layout) and the log says so; without, they start as initialised
    (objectness bias -4.5). Either way the 35 MB file is read once: the heads come from
    what loading the rest kept of it."""
    import vswarm_train.darknet as darknet_module
    import vswarm_train.train as train_module
    from tests.test_darknet import coco_like_weights

    coco = coco_like_weights(tmp_path / "coco.weights")
    reads = []
    read_weights = darknet_module.read_weights

    def counted(path):
        reads.append(path)
        return read_weights(path)

    monkeypatch.setattr(darknet_module, "read_weights", counted)
    seen = []
    original = train_module.train_one_epoch

    def first_state(model, *args, **kw):
        if not seen:
            seen.append(model.module_list[15].Conv2d.bias.detach().clone())
        return original(model, *args, **kw)

    monkeypatch.setattr(train_module, "train_one_epoch", first_state)
    lines = []
    cfg = _cfg(tiny_data, tmp_path, "heads", epochs=1, weights=tmp_path / "coco.weights")
    train(cfg, Hyp(heads_from_weights=from_weights), log=lines.append)
    theirs = coco.module_list[15].Conv2d.bias.detach()[:5]
    said = [line for line in lines if "box and objectness filters from the file" in line]
    if from_weights:
        assert torch.equal(seen[0][:5], theirs) and len(said) == 1
    else:
        assert seen[0][4] == -4.5 and not said
    assert reads == [tmp_path / "coco.weights"]


def test_a_run_says_how_many_decoys_it_pastes(tmp_path):
    """A dataset whose first training image has a decoys file of two boxes: a run with decoys 1
    says so (2 boxes in 1 image, 1 pasted a sample); with the paper's 0 it says nothing."""
    data = write_dataset(
        tmp_path / "d", 6, 3, FlightConfig(width=160, height=120, min_range=1.5, max_range=3)
    )
    first = sorted((tmp_path / "d" / "images" / "train").iterdir())[0]
    decoys = tmp_path / "d" / "decoys" / "train" / f"{first.stem}.txt"
    decoys.parent.mkdir(parents=True)
    decoys.write_text("0 0.2 0.2 0.1 0.1\n0 0.8 0.2 0.1 0.1\n")
    said = {}
    for n in (1, 0):
        lines = []
        train(_cfg(data, tmp_path, f"decoys{n}", epochs=1), Hyp(decoys=n), log=lines.append)
        said[n] = [line for line in lines if line.startswith("decoys:")]
    assert said[1] == [
        "decoys: 2 boxes of what is not a drone in 1 training images, 1 pasted into each sample "
        "with no label"
    ]
    assert said[0] == []


def test_a_run_with_background_images_and_no_decoys_names_the_command_that_boxes_them(tmp_path):
    """A synthetic dataset with its frames with no drone removed says nothing of decoys. With
    the label files of two of its three training images emptied, and a background share of 0.8
    that lists each of them ceil(0.8 * 1 / (0.2 * 2)) = 2 times, a run that would paste decoys
    but finds no decoys file counts the two images once each and names `vswarm dataset
    decoys`; the paper's decoys 0 says nothing."""
    root = tmp_path / "d"
    data = write_dataset(
        root, 6, 3, FlightConfig(width=160, height=120, min_range=1.5, max_range=3)
    )
    for label in (root / "labels").rglob("*.txt"):
        if not label.read_text().strip():  # a frame the drone left
            label.unlink()
            (root / "images" / label.parent.name / f"{label.stem}.png").unlink()
    said = {}
    for name, n in (("drones", 1), ("background", 1), ("paper", 0)):
        if name == "background":
            labels = sorted((root / "labels" / "train").iterdir())
            assert len(labels) == 3
            for label in labels[:2]:
                label.write_text("")
        lines = []
        cfg = _cfg(data, tmp_path, name, epochs=1, background_share=0.8)
        train(cfg, Hyp(decoys=n), log=lines.append)
        said[name] = [line for line in lines if line.startswith("decoys:")]
        if name == "background":
            assert any("2 background images of 3, each 2 times" in line for line in lines)
    assert said["background"] == [
        "decoys: none for the 2 background images; after this run, `vswarm dataset decoys` with "
        "its best.pt boxes what it takes for a drone in them, for the next run to paste in "
        "(README, section 2)"
    ]
    assert said["drones"] == [] and said["paper"] == []
