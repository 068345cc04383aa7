# The peers side by side on Marschner-Lobb (1-D TF, which all of them can render): jaxvr's
# post and segment methods, the plain JAX ray marcher, VolPack's shear-warp renderer (a C
# harness built with gcc; needs libvolpack1-dev) and VTK's two ray casters (vtk =
# vtk_fixed_point and vtk_gpu; optional extra `peers` plus libosmesa6, else skipped with a note).
# A few minutes on 2 cores.
kind: time_vs_error
name: peers
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 32, image_size: 64, tf_resolution: 128}
  methods: [post, segment]
  formulas: [kraus]
  lookups: [linear]
  n_slices: [8, 16, 32, 64, 128, 256]
  tf_resolutions: [128]
  reference_subpixels: 1
  peers: [plain_jax, volpack, vtk]
  error_levels: [0.1, 0.03, 0.01]
  repeats: 5
