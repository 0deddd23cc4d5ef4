# Paper Table 2, row 4: the full stage 1 (+ depth init, DBSCAN pruning), its TSDF mesh, no refinement.
name: sugar2d-coarse
description: "Table 2: full stage 1 (+ depth init, DBSCAN pruning unless masks composite the background), its TSDF mesh, no refinement."
base: sugar2d
tables: {2: 4}  # paper table: row
overrides:
  stop_after_stage1: true
