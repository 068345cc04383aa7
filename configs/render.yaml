# Every method and formula on the bundled default scene against the float64 reference
# (2 x 2 sub-pixel rays): images side by side, error maps, RMSE / max abs / PSNR, times.
kind: render
name: render
scene:
  name: default
  size: 32
  image_size: 64
  tf_resolution: 64
render:
  methods: [post, segment, frustum]
  formulas: [kraus, engel, exact]
  lookups: [linear]
  n_slices: [32, 128]
  reference_subpixels: 2
  repeats: 3
