"""Detection thresholds, read by evaluation, detection and export alike (reference §6)."""

EVAL_CONF = 0.001  # AP is scored over every detection above this confidence
EVAL_IOU = 0.6  # NMS IoU for AP
DEPLOY_CONF = 0.5  # the paper's deployment thresholds: what the flight stack keeps
DEPLOY_IOU = 0.6
PREVIEW_CONF = 0.1  # val_batch<k>_pred.jpg also shows weaker detections, in another colour
