"""Detection thresholds, read by evaluation, detection and export alike (reference §6), and
the ones a weights file recommends flying with."""

from __future__ import annotations

from pathlib import Path

from .darknet import load_tensor_file
from .formats import FormatError

EVAL_CONF = 0.001  # AP is scored over every detection above this confidence
EVAL_IOU = 0.6  # NMS IoU for AP
DEPLOY_CONF = 0.5  # the paper's deployment thresholds: what the flight stack keeps
DEPLOY_IOU = 0.6
PREVIEW_CONF = 0.1  # val_batch<k>_pred.jpg also shows weaker detections, in another colour


def file_is_legacy_pickle(path: Path) -> bool:
    """True for torch's legacy (non-zip) format: the file does not start with the zip magic."""
    with open(path, "rb") as f:
        return f.read(2) != b"PK"


def recommended_thresholds(weights: Path, confidence: float | None) -> dict:
    """The thresholds to fly with: ``confidence`` where given, else the F1-best one that
    training found on its validation split (kept in our checkpoints), else the paper's."""
    if confidence is not None:
        return {"confidence": confidence, "nms_iou": DEPLOY_IOU, "source": "given"}
    found = None
    if Path(weights).suffix == ".pt" and not file_is_legacy_pickle(Path(weights)):
        state = load_tensor_file(Path(weights))
        found = state.get("best_f1") if isinstance(state, dict) else None
    if found is None:
        return {"confidence": DEPLOY_CONF, "nms_iou": DEPLOY_IOU, "source": "paper"}
    keys = ("confidence", "P", "R", "F1")
    if not isinstance(found, dict) or not all(isinstance(found.get(k), float) for k in keys):
        raise FormatError(f"{weights}: best_f1 is not a mapping of {', '.join(keys)} to numbers")
    return {
        "confidence": float(found["confidence"]),
        "nms_iou": DEPLOY_IOU,
        "source": "best F1 on the training run's validation split",
        "validation": {k: float(found[k]) for k in ("P", "R", "F1")},
    }
