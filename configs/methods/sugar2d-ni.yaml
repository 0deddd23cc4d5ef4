# Paper Table 2, row 2: + normal init (SfM surfels oriented by the prior normals).
name: sugar2d-ni
description: "Table 2: 2DGS + normal init (SfM surfels oriented by the prior normals)."
base: sugar2d
tables: {2: 2}  # paper table: row
overrides:
  stop_after_stage1: true
  pipeline.model.init_depth_samples: false
  pipeline.model.lambda_normal_prior: 0.0
  pipeline.model.dbscan: false
