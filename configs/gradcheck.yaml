# Render-and-loss gradients against central finite differences, every method x formula
# (float64). A few minutes on 2 cores.
kind: gradcheck
name: gradcheck
scene:
  name: default
  size: 16
  image_size: 16
  tf_resolution: 16
gradcheck:
  methods: [post, segment, frustum]
  formulas: [kraus, engel, exact]
  n_slices: 16
  directions: 4
  fd_step: 1.0e-5
  tolerance: 1.0e-5
