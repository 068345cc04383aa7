# Paper Fig. 5 (Kraus 2008, §5): isolines of constant gradient magnitude (blue) on a
# semi-transparent skin isosurface (light red) of the CT head (Debian invesalius-examples),
# through a 2-D TF over (HU, |grad HU|). The ear (a 64 x 93 x 64 voxel crop, x y z) and the
# whole head (2x downsampled); post, segment and frustum at 512² with 300 slices each, against
# the float64 reference (1 ray per pixel, steps of half a voxel). About 15 minutes on 2 cores,
# most of it the two references. Results: docs/paper.md.
kind: paper_fig5
name: paper_fig5
paper_fig5:
  volumes: [ear, head]
  methods: [post, segment, frustum]
  image_size: 512
  n_slices: 300
  reference_subpixels: 1
  reference_step: 0.5
  line_threshold: 0.05
  tolerance_px: 1
  min_curve_pixels: 20
  scene:
    smoothing_mm: 2.0
    ear_start: [26, 64, 0]
    ear_size: [64, 93, 64]
    head_downsample: 2
    iso_hu: -400.0
    band_hu: 30.0
    value_bins: 9
    gradient_bins: 16
    gradient_quantiles: [0.01, 0.6]
    isoline_quantiles: [0.1, 0.25, 0.4]
    skin_tau: 2.5
    line_tau: 15.0
