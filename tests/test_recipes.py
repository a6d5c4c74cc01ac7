"""Which recipe a run gets: the paper's for runs as long as the paper's, otherwise short from
weights and scratch from none."""

from __future__ import annotations

from dataclasses import replace

import pytest

from vswarm_train.recipes import AUTO_PAPER_UPDATES, RECIPES, choose_recipe, recipe_file
from vswarm_train.train_config import Hyp, TrainConfig


def test_the_papers_run_gets_the_papers_recipe():
    """9,891 images x 77 epochs / 64 = 11,901 updates >= 10,000: paper."""
    choice = choose_recipe("auto", train_images=9891, epochs=77, pretrained=True)
    assert choice.name == "paper" and choice.path == recipe_file("paper")
    assert choose_recipe("auto", train_images=9891, epochs=77, pretrained=False).name == "paper"
    assert "11901 updates" in choice.reason


def test_a_cpu_run_gets_the_short_recipe_or_from_scratch_the_scratch_one():
    """540 images x 10 epochs / 64 = 84.4, rounded up to 85 updates: short from weights,
    scratch from none."""
    choice = choose_recipe("auto", train_images=540, epochs=10, pretrained=True)
    assert choice.name == "short"
    assert choice.reason.endswith(
        "85 updates of 64 images < 10000 (the paper's run: 11,900), from weights"
    )
    choice = choose_recipe("auto", train_images=540, epochs=10, pretrained=False)
    assert choice.name == "scratch" and choice.path == recipe_file("scratch")
    assert choice.reason.endswith("from scratch")


def test_the_switch_is_at_ten_thousand_updates():
    """64 images per epoch make one update each: 9,999 epochs short, 10,000 paper."""
    assert AUTO_PAPER_UPDATES == 10_000
    assert choose_recipe("auto", train_images=64, epochs=9_999, pretrained=True).name == "short"
    assert choose_recipe("auto", train_images=64, epochs=10_000, pretrained=True).name == "paper"


def test_named_recipes_are_taken_as_given():
    assert choose_recipe("short", train_images=10**6, epochs=300, pretrained=False).name == "short"
    assert choose_recipe("paper", train_images=1, epochs=1, pretrained=True).name == "paper"
    assert choose_recipe("scratch", train_images=1, epochs=1, pretrained=True).name == "scratch"
    with pytest.raises(ValueError, match="recipe must be one of"):
        choose_recipe("fast", train_images=1, epochs=1, pretrained=True)


def test_the_scratch_recipe_is_the_short_one_with_more_drones_pasted():
    """scratch.yaml names short.yaml as its base and changes copy_paste (6 against 2),
    obj_ignore (0.7 against the paper's 1) and close_mosaic (3 against 5) only: the last two
    are what it and the demo were measured with."""
    short, scratch = (Hyp.load(recipe_file(name)) for name in ("short", "scratch"))
    assert (short.copy_paste, scratch.copy_paste) == (2, 6)
    assert (short.obj_ignore, scratch.obj_ignore) == (1.0, 0.7)
    assert (short.close_mosaic, scratch.close_mosaic) == (5, 3)
    assert replace(scratch, copy_paste=2, obj_ignore=1.0, close_mosaic=5) == short


def test_the_default_batch_makes_the_updates_each_recipe_asks_for():
    """A recipe's ``nominal_batch`` is the images per update; a batch can be accumulated up to
    it but not split below it. So the default batch must divide every recipe's: 8 gives the
    short and scratch recipes an update every batch (8 images) and the paper's one every 8
    batches (64). A default of 64 made the short recipe's updates of 16 images updates of 64:
    a quarter of the updates it was tuned with."""
    for name in RECIPES[1:]:
        nominal = Hyp.load(recipe_file(name)).nominal_batch
        assert nominal % TrainConfig.batch == 0, (name, nominal, TrainConfig.batch)
