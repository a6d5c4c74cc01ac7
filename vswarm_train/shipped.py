"""Files shipped with the package: the top-level ``configs/`` folder, which the wheel carries as
the package data ``vswarm_train.configs`` (pyproject's ``package-dir``), read through
``importlib.resources`` so a wheel, ``pipx`` and an editable install find the same files."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def config_file(name: str) -> Path:
    """The shipped ``configs/<name>`` as a path on disk."""
    return Path(str(files("vswarm_train.configs") / name))


MODEL_CFG = config_file("yolov3-tiny.cfg")  # YOLOv3-tiny, one class: what the flight stack loads
