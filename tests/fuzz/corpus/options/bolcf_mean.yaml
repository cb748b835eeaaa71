%YAML:1.0
---
R: 3
B: 16
bolcf:
   grid_cols: 4
   patch_scales: [ 0.5 ]
   mean: [ 1, 2, 3 ]
