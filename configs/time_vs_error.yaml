# Run time against error (DESIGN §4, §7): every method x formula x slice count x TF resolution
# on three scenes, each against the float64 reference, with the plain JAX ray marcher (and
# VolPack / VTK's two mappers where available) as peers; configs/time_vs_error_full.yaml
# sweeps 8 ... 1024 slices. The reference is point-sampled (1 ray per pixel
# centre, like the methods) so the error is the integration error, not aliasing. The methods'
# TF is the reference TF (128 bins per axis) or its box mean over 4 x 4 bins (32).
# About 20 minutes on 2 cores.
kind: time_vs_error
name: time_vs_error
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 32, image_size: 64, tf_resolution: 128}
    - {name: two_field, size: 32, image_size: 64, tf_resolution: 128}
    - {name: ct_head, downsample: 4, image_size: 64, tf_resolution: 128}
  methods: [post, segment, frustum]
  formulas: [kraus, engel]
  lookups: [linear]
  n_slices: [8, 16, 32, 64, 128, 256]
  tf_resolutions: [32, 128]
  reference_subpixels: 1
  peers: [plain_jax, volpack, vtk]
  error_levels: [0.03, 0.01, 0.003]
  repeats: 3
