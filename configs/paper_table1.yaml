# Paper Table 1 (Kraus 2008, §5): 300 slices at 512², time per frame of post (1 sample),
# segment (front and back) and frustum (8 samples) on the Fig. 5 ear scene (64 x 93 x 64
# voxels, 2-D TF), the methods interleaved call by call in one process, compile time apart;
# beside the paper's 0.019 / 0.066 / 0.092 s (Quadro FX 5600). A few minutes on 2 cores.
kind: paper_table1
name: paper_table1
paper_table1:
  volume: ear
  methods: [post, segment, frustum]
  image_size: 512
  n_slices: 300
  repeats: 3
  skip_empty: true
