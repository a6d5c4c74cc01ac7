"""Training recipes: which hyperparameter file a run starts from (``configs/<recipe>.yaml``).

``paper`` is the paper's recipe, tuned for its 77 epochs on 9,891 images (about 11,900 updates
of 64 images). ``short`` is for the runs most users can afford: a few epochs on a CPU, or a
few hundred to a few thousand updates on a GPU, from pretrained weights (the paper's way);
``scratch`` is ``short`` for such a run from no weights, with more drones pasted in. ``auto``
picks by the run's length in updates of 64 images, the unit the paper's schedule is written
in, and for a short run by whether it starts from weights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .data import load_split, with_background_share
from .errors import SettingsError
from .shipped import config_file
from .train_config import Hyp

RECIPES = ("auto", "paper", "short", "scratch")
# Runs of at least this many updates of 64 images get the paper's recipe. SGD at lr 0.01 with
# a 500-update warm-up and a 2,000-update EMA ramp needs thousands of updates to settle; the
# paper's run has 11,900. Ultralytics' optimizer=auto switches from AdamW to SGD at the same
# 10,000 for the same reason.
AUTO_PAPER_UPDATES = 10_000
UPDATE_IMAGES = 64  # the paper's nominal batch: the unit of AUTO_PAPER_UPDATES


@dataclass(frozen=True)
class RecipeChoice:
    name: str  # paper, short or scratch
    path: Path  # its hyperparameter YAML
    reason: str  # one line for the log


def recipe_file(name: str) -> Path:
    """``configs/<name>.yaml`` for a named recipe (paper, short or scratch)."""
    if name not in RECIPES[1:]:
        raise SettingsError(f"recipe must be one of {RECIPES}, got {name!r}")
    return config_file(f"{name}.yaml")


def choose_recipe(
    recipe: str, *, train_images: int, epochs: float, pretrained: bool
) -> RecipeChoice:
    """The recipe to train with: ``recipe`` itself, or for ``auto`` the paper's when the run
    makes at least ``AUTO_PAPER_UPDATES`` updates of 64 images, else the short one when it
    starts from ``pretrained`` weights and the scratch one when it does not."""
    if recipe not in RECIPES:
        raise SettingsError(f"recipe must be one of {RECIPES}, got {recipe!r}")
    if recipe != "auto":
        return RecipeChoice(recipe, recipe_file(recipe), f"recipe {recipe}, as asked")
    updates = math.ceil(train_images * epochs / UPDATE_IMAGES)
    if updates >= AUTO_PAPER_UPDATES:
        chosen, relation, start = "paper", ">=", ""
    elif pretrained:
        chosen, relation, start = "short", "<", ", from weights"
    else:
        chosen, relation, start = "scratch", "<", ", from scratch"
    reason = (
        f"recipe auto -> {chosen}: {train_images} images x {epochs:g} epochs = {updates} updates "
        f"of {UPDATE_IMAGES} images {relation} {AUTO_PAPER_UPDATES} (the paper's run: 11,900)"
        f"{start}"
    )
    return RecipeChoice(chosen, recipe_file(chosen), reason)


def run_hyperparameters(
    recipe: str,
    *,
    data: Path,
    epochs: float,
    pretrained: bool,
    hyp_file: Path | None = None,
    overrides: dict[str, str] | None = None,
    background_share: float = 0.0,
) -> tuple[Hyp, str]:
    """(hyperparameters, why): ``hyp_file`` where given, else the ``recipe``'s file (``auto``
    counts the training images of ``data`` an epoch shows, with the run's ``background_share``,
    and asks whether the run starts from ``pretrained`` weights), then ``overrides``
    (``Hyp.load``)."""
    if hyp_file is not None:
        return Hyp.load(hyp_file, overrides), f"hyperparameters from {hyp_file}"
    images = 0
    if recipe == "auto":
        split = load_split(Path(data), "train", skip_bad=True)
        images = len(with_background_share(split, background_share).images)
    choice = choose_recipe(recipe, train_images=images, epochs=epochs, pretrained=pretrained)
    return Hyp.load(choice.path, overrides), choice.reason
