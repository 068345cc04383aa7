# TF recovery, solvers side by side: 8 views of the default scene rendered from a known
# Gaussian-mixture 2-D TF, a flat 16 x 16 grid TF fitted with each solver, 2 held-out views.
# About 10 minutes on 2 cores.
kind: fit
name: fit_solvers
scene:
  name: default
  size: 32
  image_size: 32
  tf_resolution: 32
fit:
  solvers: [lm, gauss_newton, adam, lbfgsb]
  method: frustum
  formula: kraus
  n_slices: 32
  n_views: 6
  validation_views: 2
  tf_resolution: 16
  max_steps: 20
  cg_steps: 6
  learning_rate: 0.3
  checkpoint_every: 5
