# Paper Table 2, row 3: + normal prior loss Ln (λn = 0.1).
name: sugar2d-np
description: "Table 2: 2DGS + normal init + normal prior loss."
base: sugar2d
tables: {2: 3}  # paper table: row
overrides:
  stop_after_stage1: true
  pipeline.model.init_depth_samples: false
  pipeline.model.dbscan: false
