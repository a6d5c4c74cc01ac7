"""Range checks of configuration values, shared by every stage's config dataclass.

Each config calls ``check_settings`` from its ``__post_init__``, so a library caller and the CLI
alike get one ValueError that names every bad setting and its value, before any work starts.
"""

from __future__ import annotations

from collections.abc import Iterable

from .errors import SettingsError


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
