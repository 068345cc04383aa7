# The README's main job: fit a 2-D TF (density x gradient magnitude) on the bundled default
# scene. Targets are rendered from a known Gaussian-mixture TF; a flat 16 x 16 grid TF is
# fitted to 4 views with Levenberg-Marquardt (matrix-free CG) and validated on a held-out
# view. About 1.5 minutes on 2 cores (83 s measured, README); prints where the report (index.html) is.
kind: fit
name: quickstart
description: fit a 2-D TF on the bundled default scene
scene:
  name: default
  size: 32
  image_size: 32
  tf_resolution: 32
fit:
  solvers: [lm]
  method: frustum
  formula: kraus
  n_slices: 32
  n_views: 4
  validation_views: 1
  tf_resolution: 16
  max_steps: 15
  cg_steps: 6
  checkpoint_every: 5
