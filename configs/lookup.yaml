# The lookup axis of the time-vs-error sweep: exact (linear) integral-table lookups against the
# paper's GPU-style nearest lookups (with its one-texel minimum box width), on Marschner-Lobb.
# Under a minute on 2 cores.
kind: time_vs_error
name: lookup
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 32, image_size: 64, tf_resolution: 128}
  methods: [segment, frustum]
  formulas: [kraus]
  lookups: [linear, nearest]
  n_slices: [8, 16, 32, 64, 128, 256]
  tf_resolutions: [128]
  reference_subpixels: 1
  peers: []
  error_levels: [0.1, 0.03, 0.01]
  repeats: 3
