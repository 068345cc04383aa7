# Paper Fig. 6 (Kraus 2008, §5): a 1-D stripe "texture" on the skin isosurface of the CT head
# (2x downsampled), embedded in a 2-D TF over (HU, texture coordinate) with
# jaxvr.datasets.textured_isosurface; post, segment and frustum at 128² and 64² (200 slices)
# against an area-averaged float64 reference (4 x 4 rays per pixel): RMSE and the luminance
# energy above 1.5 x the texture's frequency. A few minutes on 2 cores. Results: docs/paper.md.
kind: paper_fig6
name: paper_fig6
paper_fig6:
  methods: [post, segment, frustum]
  image_sizes: [128, 64]
  n_slices: 200
  smoothing_mm: 2.0
  downsample: 2
  iso_hu: -400.0
  band_hu: 30.0
  value_bins: 9
  texture_direction: [1.0, 0.3, 0.5]
  periods: 14
  tau: 10.0
  view: [0.5, -1.0, -0.35]
  reference_subpixels: 4
  reference_step: 1.0
  hf_cutoff: 1.5
