# Issue 7's matched-error targets at the issue's image size, 512^2: configs/perf_targets.yaml's
# sweep (jaxvr's methods with view-aligned and object-aligned slices against the plain JAX ray
# marcher, VolPack and VTK) on Marschner-Lobb 128^3 with a 1-D TF (every peer renders it) and
# the CT head (4x downsampled, 2-D TF), with object-aligned oversampling up to 8 (the CT's 64^2
# voxels per slice need it at 512^2). 34 min here, the float64 references 4 and 13 min of it.
# Tables: docs/perf-targets.md.
kind: time_vs_error
name: perf_targets_512
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 128, image_size: 512, tf_resolution: 128}
    - {name: ct_head, downsample: 4, image_size: 512, tf_resolution: 64}
  methods: [post, segment, frustum]
  formulas: [kraus]
  lookups: [linear]
  n_slices: [32, 64, 128, 256]
  tf_resolutions: [64]
  reference_subpixels: 1
  slicings: [view, object]
  oversample: [1, 2, 4, 8]
  peers: [plain_jax, volpack, vtk]
  error_levels: [0.03, 0.01, 0.003]
  repeats: 3
