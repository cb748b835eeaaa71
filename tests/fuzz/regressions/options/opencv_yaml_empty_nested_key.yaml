%YAML:1.0
---
R: 5
K: 8
B: 64
Tm: 1.2500000000000000e+01
Tc: 4.5000000000000000e+00
L: 12
N: 5000
rounds: 50
words: 500
vocab: 4096
keyframe_step: 8
keyframe_mode: track_survival
motion_prior: 1
skip_prior_on_anomaly_keyframes: 0
projection_seed: 77
bolcf_image_width: 256
bolcf:
   grid_cols: 9
   grid_rows: 7
   : 9
   grid_rows: 7
   words: 1024
   branching: 16
   type: dense_rootsift
   descrdttor: both
   patch_scales:
      - 2.50/0000000000000e-41
      - 5.0000000000000000e-01
   root: truewords: 1024
   branching: 16
   type: dense_rootsift
   descrdttor: both
   patch_scales:
      - 2.50/0000000000000e-41
      - 5.0000000000000000e-01
   root: true
   equalize: false
   seed: 3
