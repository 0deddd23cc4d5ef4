# Paper Table 2, row 1: plain 2DGS (no priors, no DBSCAN, no refinement), TSDF mesh.
name: sugar2d-2dgs
description: "Table 2 baseline: plain 2DGS (no priors, no DBSCAN, no refinement), TSDF mesh."
base: sugar2d
tables: {2: 1}  # paper table: row
overrides:
  stop_after_stage1: true
  pipeline.datamanager.load_priors: false
  pipeline.model.init_depth_samples: false
  pipeline.model.init_normals: false
  pipeline.model.lambda_normal_prior: 0.0
  pipeline.model.dbscan: false
