%YAML:1.0
projection_seed: 1e20
