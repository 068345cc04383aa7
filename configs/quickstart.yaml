# The README's main job. Until jaxvr.fit lands this renders the bundled default scene with the
# three methods and measures them against the float64 reference.
kind: render
name: quickstart
description: the bundled default scene (Marschner-Lobb density x gradient magnitude, 2-D TF)
scene:
  name: default
  size: 32
  image_size: 64
  tf_resolution: 32
render:
  methods: [post, segment, frustum]
  formulas: [kraus]
  n_slices: [32]
  reference_subpixels: 1
  repeats: 2
