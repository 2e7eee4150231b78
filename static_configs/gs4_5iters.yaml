# GS4 with 5 optimisation iterations (the paper's best setting).
base: base.yaml
optimiser:
  iterations: 5
