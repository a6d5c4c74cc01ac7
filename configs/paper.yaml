# The paper's training recipe (reference §3-§5): `vswarm train --recipe paper`, and what `--recipe auto`
# picks for runs as long as the paper's. Every key is a field of vswarm_train.train.Hyp; any can be
# overridden on the command line: --hyp-set lr0=0.005
lr0: 0.01                # initial learning rate (SGD)
lrf: 0.05                # final learning rate as a share of lr0: 0.0005 / 0.01, cosine per epoch
momentum: 0.937          # SGD Nesterov momentum
weight_decay: 0.0005     # on convolution weights only (paper; the authors' code had 4.84e-4)
warmup_epochs: 3.0       # warm-up lasts max(warmup_epochs, warmup_iterations) batches ...
warmup_iterations: 500
warmup_max_fraction: 0.1 # ... but at most this share of the run: short runs on small sets still learn
warmup_bias_lr: 0.1      # the bias group starts here, the others at 0
warmup_momentum: 0.9     # momentum rises from this to `momentum`
heads_first: 0.0         # share of the run at its start in which only the heads step (paper: none)
heads_from_weights: false # the heads start random (objectness bias -4.5), not from the COCO file's
box: 3.54                # box loss gain = 64.3 * k_bal, k_bal = 0.055
obj: 64.3                # objectness loss gain
anchor_iou: 0.2          # width-height IoU above which a target is positive on an anchor
nominal_batch: 64        # gradients accumulate to this many images per optimiser step
ema_decay: 0.9999        # EMA decay d(u) = ema_decay * (1 - exp(-u / ramp))
ema_ramp: 2000           # updates; at most ema_ramp_max_fraction of the run's updates
ema_ramp_max_fraction: 0.17   # = 2000 / ~11,900 updates of the paper's run, which is unchanged
ema_window_max_fraction: 0.05 # the EMA averages over at most 5 % of the run: short runs still learn
mosaic: true             # every training sample is a mosaic of four
close_mosaic: 0          # epochs at the end trained on whole frames (Ultralytics' close_mosaic; paper: 0)
brightness: 0.36         # gain 1 + U(-0.36, 0.36)
flip_lr: 0.5             # horizontal flip probability
blur: 0.0                # Gaussian blur probability (the paper has none)
scale: 0.0               # mosaic tiles at the training size (the paper has no scale jitter)
multiscale: true         # each optimiser step draws a size: multiples of 32 in [S / 1.5, 1.5 S]
optimizer: sgd           # sgd (paper: Nesterov) or adamw (beta1 = momentum; try lr0 0.002, momentum 0.9)
obj_target: giou          # objectness target at positives: giou (paper: the box's GIoU) or one
obj_fine: 1.0            # objectness loss of the finest (stride 16) layer x this (paper: 1, equal)
obj_ignore: 1.0          # a negative whose box overlaps a drone by more than this IoU is left out
                         # of the objectness loss (Darknet's ignore_thresh, 0.7; paper: 1, none)
near_cells: 0.0          # a target is also positive in the neighbouring cell across an edge its
                         # centre lies within this many cells of (paper: 0, its own cell only)
copy_paste: 0            # drones pasted into each sample from other training images (paper: none)
decoys: 0                # objects that are not drones pasted in with no label, from decoys/ (paper: none)
box_loss: giou           # box loss: giou (paper: 1 - GIoU) or ciou (1 - CIoU: also the centre distance)
