# Issue 7's matched-error targets at the issue's image size, 512^2, on Marschner-Lobb 128^3 with
# a 1-D TF (every peer renders it): jaxvr's methods with view-aligned and object-aligned slices
# against the plain JAX ray marcher, VolPack and VTK. The CT head is left to the 256^2 run
# (configs/perf_targets.yaml): its float64 reference at 512^2 takes over an hour here.
# Tables: docs/perf-targets.md.
kind: time_vs_error
name: perf_targets_512
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 128, image_size: 512, tf_resolution: 128}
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
