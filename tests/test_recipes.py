"""Which recipe a run gets: the paper's for runs as long as the paper's, short otherwise."""

from __future__ import annotations

import pytest

from vswarm_train.recipes import AUTO_PAPER_UPDATES, choose_recipe, recipe_file


def test_the_papers_run_gets_the_papers_recipe():
    """9,891 images x 77 epochs / 64 = 11,901 updates >= 10,000: paper."""
    choice = choose_recipe("auto", train_images=9891, epochs=77)
    assert choice.name == "paper" and choice.path == recipe_file("paper")
    assert "11901 updates" in choice.reason


def test_a_cpu_run_gets_the_short_recipe():
    """540 images x 10 epochs / 64 = 84.4, rounded up to 85 updates: short."""
    choice = choose_recipe("auto", train_images=540, epochs=10)
    assert choice.name == "short" and "85 updates" in choice.reason


def test_the_switch_is_at_ten_thousand_updates():
    """64 images per epoch make one update each: 9,999 epochs short, 10,000 paper."""
    assert AUTO_PAPER_UPDATES == 10_000
    assert choose_recipe("auto", train_images=64, epochs=9_999).name == "short"
    assert choose_recipe("auto", train_images=64, epochs=10_000).name == "paper"


def test_named_recipes_are_taken_as_given():
    assert choose_recipe("short", train_images=10**6, epochs=300).name == "short"
    assert choose_recipe("paper", train_images=1, epochs=1).name == "paper"
    with pytest.raises(ValueError, match="recipe must be one of"):
        choose_recipe("fast", train_images=1, epochs=1)
