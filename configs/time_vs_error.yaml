# Run time against error (DESIGN §4, §7): every method x formula x slice count x TF resolution
# on three scenes, each against the float64 reference, with the plain JAX ray marcher (and
# VolPack / VTK where available) as peers. About 10-15 minutes on 2 cores.
kind: time_vs_error
name: time_vs_error
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 32, image_size: 64, tf_resolution: 256}
    - {name: two_field, size: 32, image_size: 64, tf_resolution: 128}
    - {name: ct_head, downsample: 4, image_size: 64, tf_resolution: 64}
  methods: [post, segment, frustum]
  formulas: [kraus, engel]
  lookups: [linear]
  n_slices: [8, 16, 32, 64, 128, 256]
  tf_resolutions: [64]
  reference_subpixels: 2
  peers: [plain_jax, volpack, vtk]
  error_levels: [0.03, 0.01, 0.005]
  repeats: 3
