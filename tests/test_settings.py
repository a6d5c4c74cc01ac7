"""Range checks shared by the stage configs: each rule, None skipped, every problem named."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from vswarm_train.settings import check_settings


@dataclass
class Settings:
    count: int = 1
    rate: float = 0.5
    margin: float = 0.0
    share: float = 1.0
    chance: float = 0.0
    size: int = 64
    optional: int | None = None


def check(s: Settings, **extra) -> None:
    check_settings(
        "test settings",
        s,
        at_least_one=("count", "optional"),
        positive=("rate",),
        non_negative=("margin",),
        unit=("share",),
        probability=("chance",),
        stride=("size",),
        **extra,
    )


def test_values_on_the_edges_pass():
    """1, a tiny positive, 0, exactly 1 for a share, 0 for a probability, 32 * 2: all allowed;
    an optional None is not checked."""
    check(Settings(count=1, rate=1e-9, margin=0.0, share=1.0, chance=0.0, size=64))


@pytest.mark.parametrize(
    ("field", "value", "text"),
    [
        ("count", 0, "count must be at least 1 (got 0)"),
        ("optional", 0, "optional must be at least 1 (got 0)"),
        ("rate", 0.0, "rate must be above 0 (got 0.0)"),
        ("margin", -1.0, "margin must not be negative (got -1.0)"),
        ("share", 0.0, "share must lie in (0, 1] (got 0.0)"),
        ("share", 1.5, "share must lie in (0, 1] (got 1.5)"),
        ("chance", 1.01, "chance must lie in [0, 1] (got 1.01)"),
        ("size", 48, "size must be a positive multiple of 32 px (got 48)"),
        ("size", 0, "size must be a positive multiple of 32 px (got 0)"),
    ],
)
def test_each_rule_names_the_field_and_its_value(field, value, text):
    with pytest.raises(ValueError) as e:
        check(Settings(**{field: value}))
    assert str(e.value) == f"test settings: {text}"


def test_every_problem_is_listed_with_the_callers_own():
    with pytest.raises(ValueError) as e:
        check(Settings(count=0, size=33), problems=["rate must be below share"])
    assert str(e.value) == (
        "test settings: count must be at least 1 (got 0); size must be a positive multiple of "
        "32 px (got 33); rate must be below share (got 0.5)"
    )


def test_load_settings_layers_a_file_and_overrides_and_names_each_problem(tmp_path):
    """File first, then KEY=VALUE text (parsed as YAML: "1e-3" without a dot is still a number);
    an unknown key names where it came from; a list where a mapping belongs names the file."""
    from vswarm_train.formats import FormatError
    from vswarm_train.settings import load_settings
    from vswarm_train.train_config import Hyp

    path = tmp_path / "hyp.yaml"
    path.write_text("lr0: 0.02\nmosaic: false\n")
    hyp = load_settings(Hyp, path, {"lr0": "1e-3", "close_mosaic": "2"})
    assert (hyp.lr0, hyp.mosaic, hyp.close_mosaic) == (0.001, False, 2)
    with pytest.raises(FormatError, match=r"^overrides: unknown settings \['lr'\]"):
        load_settings(Hyp, path, {"lr": "1"})
    with pytest.raises(FormatError, match=r"close_mosaic must be an integer, got 2\.5"):
        load_settings(Hyp, None, {"close_mosaic": "2.5"})
    with pytest.raises(FormatError, match="mosaic must be true or false, got 'yes please'"):
        load_settings(Hyp, None, {"mosaic": "yes please"})
    path.write_text("- lr0\n")
    with pytest.raises(FormatError, match=r"hyp\.yaml: not a mapping of settings"):
        load_settings(Hyp, path)


def test_a_file_takes_what_it_does_not_set_from_its_base(tmp_path):
    """child.yaml (base: parent.yaml) sets lr0 and takes mosaic and lr0's neighbours from
    parent.yaml; overrides still come last. A bad key in the parent names the parent; a base
    outside the folder, or a base with its own base, is an error naming the file."""
    from vswarm_train.formats import FormatError
    from vswarm_train.settings import load_settings
    from vswarm_train.train_config import Hyp

    (tmp_path / "parent.yaml").write_text("lr0: 0.02\nmosaic: false\nclose_mosaic: 2\n")
    child = tmp_path / "child.yaml"
    child.write_text("base: parent.yaml\nlr0: 0.005\n")
    hyp = load_settings(Hyp, child, {"close_mosaic": "4"})
    assert (hyp.lr0, hyp.mosaic, hyp.close_mosaic) == (0.005, False, 4)
    (tmp_path / "parent.yaml").write_text("lr: 0.02\n")
    with pytest.raises(FormatError, match=r"parent\.yaml: unknown settings \['lr'\]"):
        load_settings(Hyp, child)
    child.write_text("base: ../parent.yaml\n")
    with pytest.raises(FormatError, match=r"child\.yaml: base must name a \.yaml file beside it"):
        load_settings(Hyp, child)
    (tmp_path / "parent.yaml").write_text("base: child.yaml\n")
    child.write_text("base: parent.yaml\n")
    with pytest.raises(FormatError, match=r"parent\.yaml: a base file cannot have a base itself"):
        load_settings(Hyp, child)
