# Run time against error over the issue's full slice sweep, 8 ... 1024 slices (DESIGN §4, §7):
# every method x formula on three scenes, each against the float64 reference, with every peer:
# the plain JAX ray marcher, VolPack's shear-warp renderer (1-D TF only) and VTK's two ray
# casters (vtk = vtk_fixed_point, CPU, 1-D TF only; vtk_gpu, GLSL on Mesa llvmpipe, 1-D and
# 2-D TFs; optional extra `peers`, skipped with a note where vtk cannot render offscreen).
# To stay within ~20 minutes on 2 cores the images are 48^2 and the methods use only the
# reference TF (128 bins per axis); configs/time_vs_error.yaml is the faster sweep to 256
# slices over two TF resolutions at 64^2. Tables: docs/time-vs-error.md.
kind: time_vs_error
name: time_vs_error_full
time_vs_error:
  scenes:
    - {name: marschner_lobb, size: 32, image_size: 48, tf_resolution: 128}
    - {name: two_field, size: 32, image_size: 48, tf_resolution: 128}
    - {name: ct_head, downsample: 4, image_size: 48, tf_resolution: 128}
  methods: [post, segment, frustum]
  formulas: [kraus, engel]
  lookups: [linear]
  n_slices: [8, 16, 32, 64, 128, 256, 512, 1024]
  tf_resolutions: [128]
  reference_subpixels: 1
  peers: [plain_jax, volpack, vtk]
  error_levels: [0.03, 0.01, 0.003]
  repeats: 2
