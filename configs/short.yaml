# The short-run recipe: `vswarm train --recipe short`, and what `--recipe auto` picks for runs of
# fewer than 10,000 updates of 64 images (a CPU run, a few epochs on a GPU, a small data set)
# that start from --weights; from no weights auto picks scratch.yaml, this file with more drones
# pasted in.
# The paper's recipe (paper.yaml) is tuned for 11,900 updates; in a few hundred its SGD barely
# moves and its detector stays below the flight stack's confidence of 0.5. Each value below says
# what it changes from paper.yaml and why. Every key is a field of vswarm_train.train.Hyp;
# --hyp-set KEY=VALUE overrides any. "Measured": the demo's four synthetic training flights (540
# frames), 6 epochs at 320, batch 16, from scratch, 2 CPU cores, held-out flight; "measured on real
# clips": the 12 Halmstad clips' hand boxes, every 8th frame (313 train / 158 val frames, split by
# clip), COCO weights, 10 epochs at 416, batch 16 (`bench/train_quality.py --data real --every 8
# --epochs 10 --img 416 --weights ../shared/weights/yolov3-tiny.weights`; "from scratch": the same
# without --weights). With nominal_batch 16: real clips AP@0.5 0.908, precision / recall
# 0.887 / 0.899 at confidence 0.5 (from scratch 0.301, 0.444 / 0.101); demo AP@0.5 0.953,
# 0.929 / 0.967.
# Cross-validated by clip (2026-12-22; `bench/train_quality.py --data real --folds 3 --per-clip 4
# --epochs 10 --img 416 --batch 8 --weights ../shared/weights/yolov3-tiny.weights`: all 81
# Halmstad clips, 4 hand-boxed frames each, 3 folds balanced over distance bin and drone type),
# this file as it is: AP@0.5 0.822 +- 0.041 (folds 0.834, 0.855, 0.776), precision / recall at
# 0.5 0.880 +- 0.039 / 0.765 +- 0.037; with --fold-seed 1 0.825 +- 0.091 (0.920, 0.816,
# 0.738), 0.868 +- 0.060 / 0.775 +- 0.066. Those, and every cross-validated figure below, were
# scored on a letterboxed validation resampled with INTER_AREA; since 2026-12-24 training scores
# it as the flight stack feeds it (stretched, bilinear: data.as_flown). The same weights scored
# so: fold seed 0 0.816 +- 0.074 (folds 0.808, 0.894, 0.746, paired -0.026, +0.039, -0.030),
# recall at 0.5 0.769 +- 0.049; fold seed 1 0.814 +- 0.101 (0.915, 0.812, 0.714, paired -0.005,
# -0.004, -0.024), recall 0.787 +- 0.052. A lever cross-validated since is paired against these,
# each on the machine it ran on: on another 2-core machine the same code and command gave fold
# seed 0 0.814 +- 0.018 (folds 0.817, 0.831, 0.795), recall 0.772 +- 0.046, the mean as before
# but folds moved by up to 0.063 (floating point differs by machine), and fold seed 1 0.820 +-
# 0.090 (0.911, 0.817, 0.731), recall 0.784 +- 0.060; the levers cross-validated there
# (2026-12-24: heads_from_weights, box_loss and optimizer below) are paired against these,
# with heads_from_weights false, as this file stood then.
# With close_mosaic 3, as the file stood when lr0,
# box, scale and close_mosaic below were cross-validated against it: 0.805 +- 0.046 (folds
# 0.787, 0.857, 0.770), precision / recall at 0.5 0.881 +- 0.046 / 0.747 +- 0.030; with
# --fold-seed 1 0.812 +- 0.094 (0.907, 0.809, 0.720), 0.872 +- 0.068 / 0.753 +- 0.062. With
# that and obj_ignore 0.7, as the file stood when
# nominal_batch, blur, copy_paste and obj_ignore below were cross-validated against it: 0.809
# +- 0.028 (folds 0.826, 0.825, 0.777), precision / recall at 0.5 0.870 +- 0.041 / 0.759 +-
# 0.019; with --fold-seed 1 0.812 +- 0.091 (0.907, 0.804, 0.725), 0.879 +- 0.073 / 0.790 +-
# 0.084; trained anew (--seed 1) the first split 0.820 +- 0.046 (0.815, 0.868, 0.776), recall
# 0.784 +- 0.048, the second 0.821 +- 0.073 (0.902, 0.801, 0.760), recall 0.778 +- 0.070: the
# training seed alone moves a fold by up to 0.043 AP and the mean of three by 0.011 and 0.009.
# With nominal_batch 16 and --batch 16: AP@0.5 0.789 +- 0.036 (folds 0.777, 0.829, 0.761),
# precision / recall at 0.5 0.906 +- 0.034 / 0.599 +- 0.079;
# dealt anew (the same with --fold-seed 1): 0.774 +- 0.081 (0.868, 0.739, 0.717), 0.882 +-
# 0.067 / 0.602 +- 0.049. Which clips are held out moves AP by 0.15 between folds. (The code
# of 2026-12-21 scored fold seed 0 at 0.765 +- 0.046, recall 0.432 +- 0.081.)
# The single split above holds out 4 clips and reads 0.12 higher: the figures below are from
# that split where they do not say cross-validated, and a gain under 0.08 is within the spread.
# Each "measured" below is this file with that one value changed, as the file stood then.
lr0: 0.002               # AdamW's step is about lr0 per weight, whatever the gradient's scale
                         # (cross-validated, fold seed 0 only, 0.004 with nominal_batch 16:
                         # AP@0.5 0.771 +- 0.035, folds 0.775, 0.803, 0.733; recall at 0.5
                         # 0.599 +- 0.071: no gain; 0.001, this file: AP@0.5 0.783 +- 0.044,
                         # folds 0.766, 0.833, 0.750, paired -0.021, -0.024, -0.020, recall at
                         # 0.5 0.694 +- 0.037 against 0.747: a loss on every fold, twice what
                         # the training seed moves the mean, so the second split was not run;
                         # 0.003, against this file scored as flown: stopped after two folds,
                         # 0.801, 0.880, paired -0.007, -0.014, recall at 0.5 +0.000, -0.009:
                         # no gain)
lrf: 0.05                # as the paper: cosine to 5 % of lr0 (cross-validated, fold seed 0
                         # only, 0.2: AP@0.5 0.786 +- 0.029, folds 0.807, 0.799, 0.753, paired
                         # -0.027, -0.056, -0.023, recall at 0.5 0.728: a loss on every fold;
                         # 0.01, stopped after two folds: 0.794, 0.816, paired -0.040, -0.039,
                         # recall at 0.5 0.796, 0.741: a loss either way)
momentum: 0.9            # AdamW beta1 (Ultralytics' AdamW choice)
weight_decay: 0.0005     # as the paper (AdamW: decoupled, on convolution weights only)
                         # (cross-validated, fold seed 0 only, 0.05, AdamW's usual order:
                         # AP@0.5 0.818 +- 0.044, folds 0.805, 0.867, 0.782, paired -0.029,
                         # +0.012, +0.006, recall at 0.5 0.772: -0.004 in the mean, no gain)
warmup_epochs: 1.0       # a short run cannot spend 3 epochs warming up ...
warmup_iterations: 100   # ... nor 500 batches
warmup_max_fraction: 0.1 # and at most a tenth of the run, as the paper's setting
                         # (cross-validated, fold seed 0 only, 0.3, a warm-up of 3 epochs of 10:
                         # AP@0.5 0.826 +- 0.056, folds 0.827, 0.882, 0.769, paired -0.007,
                         # +0.027, -0.006, recall at 0.5 0.769: +0.004 in the mean, no gain)
warmup_bias_lr: 0.1      # as the paper (under AdamW every bias, BatchNorm's too, steps about
                         # this far an update at the warm-up's start)
                         # (cross-validated, fold seed 0 only, 0.0 as Ultralytics' AdamW:
                         # AP@0.5 0.767 +- 0.025, folds 0.777, 0.786, 0.738; recall at 0.5
                         # 0.512 +- 0.123; paired by fold 0.000, -0.043, -0.023: it stays;
                         # 0.01 with heads_from_weights, so that the heads' biases start near
                         # the file's: 0.832 +- 0.030, folds 0.827, 0.864, 0.804, paired
                         # -0.041, -0.009, -0.005, recall at 0.5 0.824: a loss on every fold)
warmup_momentum: 0.9     # as the paper (AdamW keeps its betas; SGD only)
heads_first: 0.0         # as the paper: every layer steps from the first update
                         # (cross-validated, fold seed 0 only, 0.2, the heads alone for the
                         # first 2 epochs of 10: AP@0.5 0.776 +- 0.024, folds 0.790, 0.789,
                         # 0.747, paired -0.044, -0.066, -0.029, recall at 0.5 0.707: a loss
                         # on every fold)
heads_from_weights: true # the heads start from the COCO file's box and objectness filters,
                         # not random: from the first update they draw boxes and score objects
                         # (cross-validated, the recipe with false: fold seed 0 AP@0.5 0.850 +-
                         # 0.036, folds 0.868, 0.873, 0.809, paired +0.050, +0.042, +0.014,
                         # recall at 0.5 0.830 +- 0.030 against 0.772, paired +0.028, +0.093,
                         # +0.056; fold seed 1 0.835 +- 0.085, folds 0.914, 0.845, 0.745,
                         # paired +0.004, +0.028, +0.014, recall 0.827 +- 0.051 against 0.784:
                         # a gain on all six folds, the means +0.036 and +0.015, beyond what the
                         # training seed moves them, 0.011 and 0.009; both against the recipe
                         # re-measured on the machine these ran on, at the top: 0.814 and 0.820;
                         # fold seed 0 trained anew, --seed 1: 0.843 +- 0.052, folds 0.828,
                         # 0.901, 0.801, paired +0.011, +0.070, +0.006, recall 0.840; with the
                         # stride-16 head's tw, th biases shifted by log of the anchor ratio, as
                         # COCO trained it with mask 1,2,3 (screened by a patch, fold seed 0):
                         # 0.821 +- 0.062, folds 0.838, 0.873, 0.752, -0.030, 0.000, -0.057
                         # against the filters as they are, which it keeps; the objectness
                         # filters alone, the box filters left random (a patch, fold seed 0):
                         # 0.830 +- 0.013, folds 0.839, 0.836, 0.815, against both -0.029,
                         # -0.037, +0.006, against neither +0.022, +0.005, +0.020, recall at
                         # 0.5 0.812: the objectness filters give about half the gain)
box: 3.54                # as the paper: 64.3 * k_bal, k_bal = 0.055 (cross-validated, fold
                         # seed 0 only, twice, 7.08: AP@0.5 0.790 +- 0.029, folds 0.799, 0.814,
                         # 0.758, paired +0.012, -0.043, -0.012, recall at 0.5 0.707 +- 0.037
                         # against 0.747: no gain; half, 1.77: 0.812 +- 0.060, folds 0.768,
                         # 0.880, 0.788, paired -0.019, +0.023, +0.018, recall 0.778 +- 0.049:
                         # +0.007 in the mean, within what the training seed moves; both
                         # against close_mosaic 3)
obj: 64.3                # as the paper
anchor_iou: 0.2          # as the paper (measured on real clips, 0.1: AP@0.5 0.795, recall 0.658;
                         # cross-validated, fold seed 0 only, 0.3, fewer anchors positive per
                         # drone: stopped after two folds, AP@0.5 0.804, 0.814, paired -0.004,
                         # -0.080, recall at 0.5 -0.093, -0.093: a loss on both)
nominal_batch: 8         # an update every 8 images, not 64: eight times the updates per epoch
                         # (cross-validated against 16, the two splits at the top: AP@0.5
                         # paired by fold +0.049, -0.004, +0.016 and +0.039, +0.065, +0.008,
                         # recall at 0.5 up 0.16 and 0.19; measured, 64: AP@0.5 0.856, recall
                         # 0.421). Every other figure in this file and in scratch.yaml was
                         # measured with 16, and batch 16. (Cross-validated, 4 with --batch 4:
                         # AP@0.5 0.821 +- 0.007 and 0.829 +- 0.100, paired by fold -0.011,
                         # +0.004, +0.043 and +0.027, +0.015, +0.010, recall at 0.5 0.812 and
                         # 0.840: within what the training seed moves, so 8 stays, and with
                         # it vswarm train's --batch 8.)
ema_decay: 0.9999        # as the paper, with its short-run bounds:
ema_ramp: 2000
ema_ramp_max_fraction: 0.17
ema_window_max_fraction: 0.05 # (cross-validated, fold seed 0 only, 0.15, an average over
                         # three times as many updates: AP@0.5 0.810 +- 0.045, folds 0.833,
                         # 0.839, 0.758, paired -0.001, -0.016, -0.018, recall at 0.5 0.738,
                         # paired -0.009, -0.028, -0.046: a loss on every fold)
mosaic: true             # as the paper: four frames per sample, more drones and backgrounds
                         # (cross-validated, the setting above, false: fold seed 0 AP@0.5 0.778
                         # +- 0.056, recall 0.611 +- 0.097, paired by fold +0.032, -0.017,
                         # -0.048; fold seed 1 0.783 +- 0.129, recall 0.614 +- 0.093, paired
                         # +0.023, +0.080, -0.077: no gain beyond the spread, so it stays on)
close_mosaic: 5          # the last 5 epochs see whole frames, as validation and the drone do
                         # (cross-validated against 3, the second setting at the top: fold seed
                         # 0 AP@0.5 0.822 +- 0.041, paired by fold +0.047, -0.002, +0.006; fold
                         # seed 1 0.825 +- 0.091, paired +0.013, +0.007, +0.018; recall at 0.5
                         # up on all six folds, by 0.009-0.028, to 0.765 and 0.775: a gain on
                         # both splits beyond what the training seed moves the mean, 0.011 and
                         # 0.009; 0, mosaic to the end, fold seed 0 only: 0.762 +- 0.029, folds
                         # 0.749, 0.796, 0.741, paired against 3 -0.038, -0.061, -0.029, recall
                         # 0.716: a loss on every fold; 7, fold seed 0 only, against 5: 0.793
                         # +- 0.052, folds 0.795, 0.845, 0.740, paired -0.039, -0.011, -0.036,
                         # recall 0.759: a loss on every fold). A run of at most 5 epochs (a --time
                         # run on many frames) never sees a mosaic (measured, bench/footage_train.py
                         # --per-clip 0 --time 20 --fold 1 --background --background-every 3, 0:
                         # mosaic for the whole 0.3 epochs: AP@0.5 0.786 against 0.812, within the
                         # 0.047 that the training seed moves that path's fold 2).
brightness: 0.36         # as the paper (cross-validated, fold seed 0 only, 0.6: AP@0.5
                         # 0.827 +- 0.038, folds 0.807, 0.871, 0.804, paired -0.027, +0.016,
                         # +0.028, recall at 0.5 0.778, paired +0.012: +0.005 in the mean,
                         # within what the training seed moves)
flip_lr: 0.5             # as the paper
blur: 0.0                # as the paper: none (cross-validated, 0.5: AP@0.5 0.826 +- 0.061
                         # and 0.821 +- 0.120, folds 0.805, 0.894, 0.778 and 0.941, 0.820,
                         # 0.701, paired -0.021, +0.069, +0.001 and +0.034, +0.016, -0.024;
                         # recall at 0.5 0.799 and 0.793: within what the training seed moves;
                         # fold seed 0 only, against close_mosaic 5, with brightness 0.6 too:
                         # stopped after two folds, 0.774, 0.822, paired -0.060, -0.034, recall
                         # at 0.5 -0.019, -0.037: a loss on both)
scale: 0.5               # each mosaic tile's long side x U(0.5, 1.5): drones at more sizes than
                         # the footage has (measured on real clips, 0: AP@0.5 0.786, recall 0.576;
                         # cross-validated, this file, 0.75: fold seed 0 AP@0.5 0.836 +- 0.062,
                         # folds 0.806, 0.907, 0.794, paired +0.019, +0.050, +0.024, recall at
                         # 0.5 0.793 against 0.747; fold seed 1 0.790 +- 0.066, folds 0.864,
                         # 0.765, 0.740, paired -0.043, -0.044, +0.020, recall 0.725 against
                         # 0.753: a gain on one split, a loss on the other, +0.004 over the six
                         # folds; 0, the paper's: fold seed 0 0.824 +- 0.035, folds 0.790,
                         # 0.860, 0.824, paired +0.003, +0.003, +0.054, recall 0.796; fold seed
                         # 1 0.762 +- 0.090, folds 0.842, 0.781, 0.664, paired -0.065, -0.028,
                         # -0.056, recall 0.722: each way a gain on the first split and a loss
                         # on the second, so 0.5 stays)
multiscale: false        # one size: a short run has no updates to spare on sizes it never flies at
                         # (cross-validated, fold seed 0 only, true, sizes 288-608 about 416:
                         # stopped after two folds, AP@0.5 0.714, 0.812, paired -0.120, -0.043,
                         # recall at 0.5 0.750, 0.806, paired -0.037, +0.019: a loss)
optimizer: adamw         # Ultralytics' optimizer=auto also takes AdamW below 10,000 updates
                         # (cross-validated, fold seed 0, sgd at the paper's lr0 0.01 and
                         # momentum 0.937: the loss went NaN in the first fold's third epoch)
obj_target: one          # objectness learns 1 at every positive, not its box's GIoU: scores clear
                         # the flight stack's 0.5 while boxes are still rough
                         # (measured, giou: AP@0.5 0.921, recall 0.463; cross-validated, fold
                         # seed 0 only, giou with heads_from_weights: AP@0.5 0.827 +- 0.030,
                         # folds 0.843, 0.845, 0.792, paired -0.025, -0.028, -0.017, recall at
                         # 0.5 0.552 against 0.830: a loss on every fold)
obj_fine: 1.0            # as the paper (measured, 4 as Ultralytics: AP@0.5 0.939, recall 0.901;
                         # on real clips: 0.609, 0.557)
obj_ignore: 1.0          # as the paper: every prediction not assigned a drone learns "background"
                         # (cross-validated, the setting above, 0.7 as Darknet's ignore_thresh,
                         # cells whose box already covers a drone left out: fold seed 0 AP@0.5
                         # 0.809 +- 0.028, folds 0.826, 0.825, 0.777, recall at 0.5 0.759
                         # against 0.747; fold seed 1 0.812 +- 0.091, folds 0.907, 0.804, 0.725,
                         # recall 0.790 against 0.753; paired against 1 by fold +0.039, -0.032,
                         # +0.007 and +0.000, -0.005, +0.005: no difference beyond what the
                         # training seed moves, so the paper's stays; measured on real clips, as
                         # the file stood 2026-12-17, 0.7: AP@0.5 0.920, recall 0.741, against
                         # 1: 0.910, 0.652; scratch.yaml keeps 0.7)
near_cells: 0.0          # as the paper: each drone positive in the cell of its centre only
                         # (cross-validated, fold 1 of fold seed 0 only, 0.5 as YOLOv5: AP@0.5
                         # 0.683 against 0.777, precision / recall at 0.5 0.503 / 0.833: scores
                         # rise at drones and elsewhere alike)
copy_paste: 2            # two drones pasted into each sample, cut out of other training frames
                         # and blended in by their own pixels: each drone against other clips'
                         # backgrounds (cross-validated, the setting above, 0: AP@0.5 0.797 +-
                         # 0.021 and 0.788 +- 0.110, folds 0.809, 0.809, 0.773 and 0.905, 0.772,
                         # 0.686, paired -0.017, -0.016, -0.004 and -0.002, -0.032, -0.039;
                         # recall at 0.5 0.639 +- 0.061 and 0.636 +- 0.037 against 0.759 and
                         # 0.790: it stays; 4, fold seed 0 only, against close_mosaic 5's
                         # file: 0.817 +- 0.020, folds 0.795, 0.826, 0.832, paired -0.039,
                         # -0.030, +0.056, recall at 0.5 0.799 +- 0.037 against 0.765, by fold
                         # +0.019, -0.028, +0.111: -0.004 in the mean, no gain, so 2 stays;
                         # with heads_from_weights, the close_mosaic epochs pasting none
                         # (screened by a patch): fold seed 0 0.866 +- 0.048, folds 0.843,
                         # 0.922, 0.834, paired -0.025, +0.049, +0.025, recall at 0.5 0.818,
                         # paired -0.012; fold seed 1 0.830 +- 0.102, folds 0.917, 0.856,
                         # 0.718, paired +0.003, +0.010, -0.027, recall 0.802, paired -0.025:
                         # +0.006 over the six folds, recall lower on five: no gain;
                         # measured on real clips, 0: AP@0.5 0.920, recall
                         # 0.741; from scratch, 0: AP@0.5 0.195, recall 0.032; measured, 0:
                         # AP@0.5 0.934, recall 0.901)
decoys: 2                # two objects that are not drones pasted into each sample with no box,
                         # where the dataset's decoys/ boxes them (the birds and aircraft of
                         # footage without a drone); inert without (screened by a patch:
                         # bench/footage_train.py --per-clip 0 --time 20 --background
                         # --background-every 3, the five background clips' hand boxes, three
                         # folds: at the least confidence with at most 0.02 false positives a
                         # negative frame, 0.86, 0.90, 0.88 against 0.99, 0.98, 0.99, recall
                         # 0.546, 0.435, 0.435 against 0.065, 0.259, 0.056, a gain on every fold;
                         # false positives a frame at 0.5 0.86, 1.24, 1.11 against 1.94, 2.23,
                         # 2.49, at 0.9 0.00, 0.02, 0.00 against 0.60, 0.54, 0.86; AP@0.5 0.812,
                         # 0.827, 0.796 against 0.804, 0.881, 0.762, within the spread; recall
                         # at 0.5 0.778, 0.824, 0.759 against 0.861, 0.889, 0.833; through
                         # --decoys and this value, fold 1 only: AP@0.5 0.851, recall 0.417
                         # from 0.88, where the false positives are within 0.02 a frame)
box_loss: giou           # as the paper (cross-validated, fold seed 0 only, ciou, 1 - CIoU:
                         # AP@0.5 0.820 +- 0.034, folds 0.820, 0.854, 0.786, paired +0.003,
                         # +0.023, -0.008, recall at 0.5 0.781, paired +0.009: within what the
                         # training seed moves)
