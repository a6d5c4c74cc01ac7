"""Settings dataclasses: each field's help written once (``setting``), the one loader for every
one of them (``load_settings``: a YAML file, then ``KEY=VALUE`` overrides) and their range checks.

Each config calls ``check_settings`` from its ``__post_init__``, so a library caller and the CLI
alike get one error that names every bad setting and its value, before any work starts.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from .errors import SettingsError
from .formats import FormatError, read_yaml

ConfigT = TypeVar("ConfigT")


def check_settings(
    what: str,
    settings: object,
    *,
    at_least_one: Iterable[str] = (),
    positive: Iterable[str] = (),
    non_negative: Iterable[str] = (),
    unit: Iterable[str] = (),
    probability: Iterable[str] = (),
    stride: Iterable[str] = (),
    problems: Iterable[str] = (),
) -> None:
    """Raise ValueError listing every field of ``settings`` out of its range.

    ``at_least_one``: counts >= 1; ``positive``: > 0; ``non_negative``: >= 0; ``unit``: shares
    in (0, 1]; ``probability``: in [0, 1]; ``stride``: px, positive multiples of 32 (the model's
    stride). A field set to None (an optional setting left out) is not checked. ``problems``:
    further ones the caller found, as "field must ...".
    """
    rules = (
        (at_least_one, "must be at least 1", lambda v: v >= 1),
        (positive, "must be above 0", lambda v: v > 0),
        (non_negative, "must not be negative", lambda v: v >= 0),
        (unit, "must lie in (0, 1]", lambda v: 0 < v <= 1),
        (probability, "must lie in [0, 1]", lambda v: 0 <= v <= 1),
        (stride, "must be a positive multiple of 32 px", lambda v: v > 0 and v % 32 == 0),
    )
    found = [
        f"{name} {text}"
        for names, text, ok in rules
        for name in names
        if getattr(settings, name) is not None and not ok(getattr(settings, name))
    ]
    found += list(problems)
    if found:
        details = "; ".join(f"{p} (got {getattr(settings, p.split()[0])!r})" for p in found)
        raise SettingsError(f"{what}: {details}")


def merge_rules(rule_sets: Iterable[dict]) -> dict:
    """One ``check_settings`` keyword set from several (each concern's ``rules()``): the field
    names of each kind of rule, and the problems, put together."""
    merged: dict[str, tuple] = {}
    for rules in rule_sets:
        for kind, names in rules.items():
            merged[kind] = (*merged.get(kind, ()), *names)
    return merged


def setting(default: Any, help: str) -> Any:
    """A dataclass field with its default and its help, written once: ``vswarm ... --help`` and
    the YAML loaders read the help from here (``setting_help``)."""
    return dataclasses.field(default=default, metadata={"help": help})


def setting_help(config_type: type) -> dict[str, str]:
    """Each field's help (``setting``) by name; "" for a field declared without one."""
    return {f.name: f.metadata.get("help", "") for f in dataclasses.fields(config_type)}


def _settings_doc(
    path: Path, section: str | None, *, may_have_base: bool = True
) -> tuple[dict, dict[str, str]]:
    """(the file's settings, the file each came from). ``base: NAME.yaml`` (a file beside this
    one, itself without a base) supplies every setting the file does not set, so a preset that
    differs from another in a few values names only those."""
    doc: Any = read_yaml(path) or {}
    if not isinstance(doc, dict):
        raise FormatError(f"{path}: not a mapping of settings")
    if section is not None:
        doc = doc.get(section)
        if not isinstance(doc, dict):
            raise FormatError(f"{path}: no {section} mapping")
    doc = dict(doc)
    base = doc.pop("base", None)
    where = {key: str(path) for key in doc}
    if base is None:
        return doc, where
    if not may_have_base:
        raise FormatError(f"{path}: a base file cannot have a base itself")
    if not isinstance(base, str) or Path(base).name != base or not base.endswith(".yaml"):
        raise FormatError(f"{path}: base must name a .yaml file beside it, got {base!r}")
    base_doc, base_where = _settings_doc(path.parent / base, section, may_have_base=False)
    return {**base_doc, **doc}, {**base_where, **where}


def load_settings(
    config_type: type[ConfigT],
    path: Path | None = None,
    overrides: Mapping[str, str] | None = None,
    *,
    section: str | None = None,
    what: str = "settings",
    renamed: Mapping[str, str] | None = None,
) -> ConfigT:
    """A settings dataclass from a YAML file (its ``section`` mapping, if named), then
    ``overrides`` (``KEY=VALUE`` text from the command line, each value parsed as a YAML scalar),
    each value checked against its field's type and then by the class's own ``check_settings``.

    A file may start from another (``base: NAME.yaml``, see ``_settings_doc``); a key of
    ``renamed`` in the file is read as its new name (a file written before the rename).
    Every settings class is loaded this way, so ``vswarm label --settings F --set k=v`` and
    ``vswarm train --hyp F --hyp-set k=v`` mean the same thing. Raises FormatError naming the file
    (or "overrides") and the key.
    """
    doc, where = _settings_doc(path, section) if path else ({}, {})
    for old, new in (renamed or {}).items():
        if old in doc and new not in doc:
            doc[new], where[new] = doc.pop(old), where.pop(old)
    for key, text in (overrides or {}).items():
        try:
            doc[key] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise FormatError(f"overrides: {key}={text!r} is not a YAML value") from None
        where[key] = "overrides"
    types = typing.get_type_hints(config_type)
    names = [f.name for f in dataclasses.fields(config_type) if f.init]
    unknown = sorted(set(doc) - set(names))
    if unknown:
        origin = ", ".join(sorted({where[k] for k in unknown}))
        raise FormatError(f"{origin}: unknown {what} {unknown}")
    values = {}
    for key, value in doc.items():
        try:
            values[key] = _as_type(value, types[key])
        except TypeError as e:
            raise FormatError(f"{where[key]}: {key} {e}, got {value!r}") from None
    try:
        return config_type(**values)
    except SettingsError as e:
        if path is None:
            raise
        raise FormatError(f"{path}: {e}") from None


def _as_type(value: Any, kind: Any) -> Any:
    """``value`` as the field type ``kind`` (int, float, bool, str, Path, or X | None)."""
    options = typing.get_args(kind) if isinstance(kind, types.UnionType) else (kind,)
    if value is None:
        if type(None) in options:
            return None
        raise TypeError("must be given")
    kind = next(k for k in options if k is not type(None))
    if kind is bool:
        if not isinstance(value, bool):
            raise TypeError("must be true or false")
        return value
    if kind in (int, float):
        what = "an integer" if kind is int else "a number"
        if kind is float and isinstance(value, str):  # YAML reads 1e-3 (no dot) as text
            try:
                value = float(value)
            except ValueError:
                raise TypeError(f"must be {what}") from None
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok or (kind is int and value != int(value)):
            raise TypeError(f"must be {what}")
        return kind(value)
    if kind in (str, Path):
        if not isinstance(value, str | int | float) or isinstance(value, bool):
            raise TypeError(f"must be a {'path' if kind is Path else 'string'}")
        return kind(str(value))
    return value
