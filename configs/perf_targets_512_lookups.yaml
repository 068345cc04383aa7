# Issue 7's matched-error targets on the CT head at 512², both table lookups: the integral
# table read by linear interpolation (the default) and at the nearest bin / table corner (the
# paper's GPU path). The float64 reference integrates the same piecewise-constant 64-bin TF
# exactly, so a nearest point lookup is post-classification with that TF itself; the plain JAX
# marcher classifies by the nearest bin too. View-aligned slices and object-aligned ones (m = 2, 4,
# 8: the CT's 64² voxels per slice need it at 512²); VolPack and VTK's CPU caster have no 2-D TFs.
# Tables: docs/perf-targets.md.
kind: time_vs_error
name: perf_targets_512_lookups
time_vs_error:
  scenes:
    - {name: ct_head, downsample: 4, image_size: 512, tf_resolution: 64}
  methods: [post, segment, frustum]
  formulas: [kraus]
  lookups: [linear, nearest]
  n_slices: [32, 64, 128, 224, 256]
  tf_resolutions: [64]
  reference_subpixels: 1
  slicings: [view, object]
  oversample: [2, 4, 8]
  peers: [plain_jax, vtk_gpu]
  error_levels: [0.03, 0.01, 0.003]
  repeats: 3
