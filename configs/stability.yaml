# Numerical stability of the pre-integration formulas and tables (no rendering): eps sweep,
# degenerate segments, float32 vs float64, table sizes 64^2..2048^2, tau and d over 12 decades.
kind: stability
name: stability
stability:
  eps: [0.0, 1.0e-14, 1.0e-12, 1.0e-10, 1.0e-8, 1.0e-6, 1.0e-4, 1.0e-2]
  table_sizes: [64, 128, 256, 512, 1024, 2048]
  decade_lo: -6
  decade_hi: 6
  points_per_decade: 2
  n_segments: 256
  fd_step: 1.0e-6
