# A real-clip detector as `vswarm simulate --sensor` flies it: the 20-minute detector of
# `bench/footage_train.py --per-clip 32 --time 20 --fold 1` (fold 1 of 3 by clip over the 81
# Halmstad clips: trained on 54 clips' autolabels, no background images), at its recommended
# confidence 0.60. Measured: detection_prob = its recall on the 27 held-out clips' hand boxes
# (0.824; the clips have no range truth, so one value at every distance); on 5 negative clips of
# birds, airplanes and helicopters (every 10th frame) 2.406 false positives a frame, of which
# 1.438 still (`vswarm eval --negatives`: at one place in half a clip's frames), so
# false_positives = 2.406 - 1.438 anew each frame and still_false_positives = 1.438. (Over the
# 3 folds, an earlier run without the still count: recall 0.821 +- 0.014, 2.63 +- 0.52 false
# positives a frame.) Not measured on real footage: range and bearing errors, taken from the
# `flightstack` preset; latency one frame at 10 Hz.
sensor:
  distances: [1.0, 10.0]
  detection_prob: [0.824, 0.824]
  range_bias: [0.0, 0.0]
  range_spread: [0.02, 0.02]
  bearing_std_deg: 3.0
  false_positives: 0.968
  still_false_positives: 1.438
  latency: 0.1
  edge_ratio: 1.0
