# The paper's resolution (Where2comm on CoPerception-UAVs): 800×450 input, 1 m BEV cells over a
# 192 m (forward) × 352 m (lateral) grid, i.e. the paper's 192 × 352 feature map, and its
# 64 feature channels (the paper's full-map bytes are log2(192·352 × 64 × 4)).
# For a GPU: one training step does not fit the 2-core CPU budget (docs/model.md).
#   cpuav train --data D --out RUN --config configs/paper_resolution.yaml --device cuda
# The data must annotate at least the grid's reach (201 m): annotation.range_m >= 201.
model:
  grid:
    range_m: 192.0
    width_m: 352.0
    m_per_cell: 1.0
  encoder:
    image_size: [450, 800]
    image_channels: [32, 64, 128]
    bev_channels: 64
  head:
    head_channels: 64
