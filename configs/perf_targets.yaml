# Issue 7's targets in one run: jaxvr's methods with view-aligned and object-aligned
# (shear-warp) slices against the plain JAX ray marcher, VolPack's shear-warp renderer and
# VTK's ray casters, at matched RMSE against the float64 reference. Marschner-Lobb 128^3 with a
# 1-D TF (every peer can render it) and the CT head (2-D TF; VolPack and VTK's CPU caster have
# no 2-D TFs). 256^2 images: the float64 reference of a 128^3 volume took 59 s at 256^2 on
# 2 cores (4x the pixels at 512^2). About 8-9.5 minutes in all. Tables: docs/perf-targets.md.
kind: time_vs_error
name: perf_targets
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 128, image_size: 256, tf_resolution: 128}
    - {name: ct_head, downsample: 4, image_size: 256, tf_resolution: 64}
  methods: [post, segment, frustum]
  formulas: [kraus]
  lookups: [linear]
  n_slices: [32, 64, 128, 256]
  tf_resolutions: [64]
  reference_subpixels: 1
  slicings: [view, object]
  oversample: [1, 2]
  peers: [plain_jax, volpack, vtk]
  error_levels: [0.03, 0.01, 0.003]
  repeats: 3
