# The from-scratch recipe: `vswarm train --recipe scratch`, and what `--recipe auto` picks for a
# short run (fewer than 10,000 updates of 64 images) that starts from no weights. It is the
# short-run recipe (short.yaml, with its reasons) but for obj_ignore and close_mosaic (below)
# and the drones pasted into each sample:
# a network that starts from nothing must learn what a drone looks like from the drones it is
# shown, and pasting more puts more of them, against more backgrounds, into every update. A
# network that starts from the COCO weights already has its features, and there the pasted
# drones cost more than they bring, so short.yaml keeps 2.
# Measured on real clips (the 12 Halmstad clips' hand boxes, every 8th frame: 313 train / 158
# val frames, split by clip), from scratch, 10 epochs at 416, batch 16, 2 CPU cores, one run each
# (`bench/train_quality.py --data real --every 8 --epochs 10 --img 416 --recipe short --hyp-set
# copy_paste=N`), AP@0.5 / recall at confidence 0.5 / wall:
#   copy_paste 0: 0.195 / 0.032 / 12.5 min    2: 0.301 / 0.101 / 11.3 min
#   copy_paste 4: 0.491 / 0.304 / (shared CPU) 6: 0.554 / 0.266 / 16.9 min
#   Ultralytics' yolov3-tiny.yaml, its defaults, the same frames: 0.481 / 0.013 / 24.2 min
# A second seed (the same command with --recipe auto --seed 1 --ultralytics PYTHON, every side
# reseeded), on a slower day of the same CPU:
#   copy_paste 6: 0.639 / 0.380 / 18.8 min; Ultralytics 0.299 / 0.000 / 38.7 min
# With the COCO weights copy_paste 6 gives AP@0.5 0.770, recall 0.816 (2: 0.908, 0.899).
base: short.yaml
copy_paste: 6            # six drones of other training frames pasted into each sample
obj_ignore: 0.7          # Darknet's ignore_thresh, which short.yaml had until 2026-12-23: its
                         # cross-validation there (no difference from 1, the paper's) started
                         # from the COCO weights; every figure in this file and `make demo`'s
                         # printed in README.md were measured from scratch with 0.7
close_mosaic: 3          # the last 3 epochs on whole frames, as short.yaml had until
                         # 2026-12-24 (its 5 was cross-validated from the COCO weights, and
                         # this file's figures and the demo's were measured with 3)
