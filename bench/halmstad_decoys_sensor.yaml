# A real-clip detector trained with mined decoys, as `vswarm simulate --sensor` flies it, at
# the confidence its training recommends: the 20-minute detectors of `bench/footage_train.py
# --per-clip 0 --time 20 --background --background-every 3 --decoys-from DIR` (3 folds by clip
# over the 81 Halmstad clips; every labelled frame; every 3rd frame of 5 negative clips as
# background images, with what each fold's first run detects on them at 0.25 as decoys: README
# section 2). Measured: detection_prob = their recall at the recommended 0.29, 0.31 and 0.48 on
# the held-out clips' hand boxes (0.833, the mean over folds; one value at every distance, as
# the clips have no range truth); on the 5 other negative clips (every 10th frame) 1.32 false
# positives a frame there, of which 0.62 still (`vswarm eval --negatives`), so false_positives
# = 1.32 - 0.62 anew each frame and still_false_positives = 0.62. Not measured on real footage:
# range and bearing errors, the `flightstack` preset's; latency one frame at 10 Hz.
sensor:
  distances: [1.0, 10.0]
  detection_prob: [0.833, 0.833]
  range_bias: [0.0, 0.0]
  range_spread: [0.02, 0.02]
  bearing_std_deg: 3.0
  false_positives: 0.70
  still_false_positives: 0.62
  latency: 0.1
  edge_ratio: 1.0
