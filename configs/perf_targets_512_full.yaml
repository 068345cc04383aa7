# The full-resolution CT head (108 x 256 x 256, downsample 1) at 512^2 with a 2-D TF (HU x
# gradient magnitude), timed to matched error against the exact float64 reference (issue 28):
# configs/perf_targets_512.yaml's CT half without its quarter-resolution volume. 256^2 voxels per
# slice need no object-aligned oversampling beyond 2 at 512^2. Peers: the plain JAX ray marcher
# and VTK's GPU caster (the other peers render 1-D TFs only). Tables: docs/perf-targets.md.
kind: time_vs_error
name: perf_targets_512_full
time_vs_error:
  scenes:
    - {name: ct_head, downsample: 1, image_size: 512, tf_resolution: 64}
  methods: [post, segment, frustum]
  formulas: [kraus]
  lookups: [linear]
  n_slices: [64, 128, 256, 512]
  tf_resolutions: [64]
  reference_subpixels: 1
  slicings: [view, object]
  oversample: [1, 2]
  peers: [plain_jax, vtk]
  error_levels: [0.03, 0.01, 0.003]
  repeats: 3
