# Issue 7's RMSE-0.003 target on the CT head at 512² with the bounded skips: the scene's TF is a
# Gaussian mixture, nowhere exactly 0, so exact empty-space skipping finds no empty brick;
# render's empty_tolerance (near-empty bricks skipped, each pixel within ~2 t) and
# early_termination (a tile stops once opaque to within t) are swept beside the exact render,
# with the paper's nearest lookups and view-aligned slices (the fastest to 0.003 in
# configs/perf_targets_512_lookups.yaml), against the plain JAX marcher at the same slice counts.
# Tables: docs/perf-targets.md.
kind: time_vs_error
name: perf_targets_512_skip
time_vs_error:
  scenes:
    - {name: ct_head, downsample: 4, image_size: 512, tf_resolution: 64}
  methods: [post, segment]
  formulas: [kraus]
  lookups: [nearest]
  n_slices: [192, 224, 256]
  tf_resolutions: [64]
  reference_subpixels: 1
  slicings: [view]
  empty_tolerances: [0.0, 1.0e-4, 1.0e-3]
  early_terminations: [0.0, 1.0e-3]
  peers: [plain_jax]
  error_levels: [0.03, 0.01, 0.003]
  repeats: 3
