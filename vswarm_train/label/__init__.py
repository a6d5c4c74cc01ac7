"""`vswarm label`: frames from footage, background subtraction, boxes, a YOLO dataset."""
