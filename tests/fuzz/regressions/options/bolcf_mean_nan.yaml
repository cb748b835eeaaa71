%YAML:1.0
---
bolcf:
   mean: [ .nan, 1 ]
