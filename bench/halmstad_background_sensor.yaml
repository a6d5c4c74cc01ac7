# A real-clip detector trained with background images, as `vswarm simulate --sensor` flies it:
# the 20-minute detectors of `bench/footage_train.py --per-clip 32 --time 20 --background
# --background-every 3` (3 folds by clip over the 81 Halmstad clips; every 3rd frame of 5
# negative clips as background images), at their recommended confidence. Measured:
# detection_prob = their recall on the held-out clips' hand boxes (0.790, the mean over folds;
# one value at every distance, as the clips have no range truth); on the 5 other negative clips
# (every 10th frame) 0.894 false positives a frame, of which 0.250 still (`vswarm eval
# --negatives`: at one place in half a clip's frames; 0.000, 0.006 and 0.744 by fold), so
# false_positives = 0.894 - 0.250 anew each frame and still_false_positives = 0.250. Not
# measured on real footage: range and bearing errors, the `flightstack` preset's; latency one
# frame at 10 Hz.
sensor:
  distances: [1.0, 10.0]
  detection_prob: [0.790, 0.790]
  range_bias: [0.0, 0.0]
  range_spread: [0.02, 0.02]
  bearing_std_deg: 3.0
  false_positives: 0.644
  still_false_positives: 0.250
  latency: 0.1
  edge_ratio: 1.0
