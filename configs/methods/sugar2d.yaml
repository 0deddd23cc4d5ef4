# The paper's method with its defaults (the config dataclasses' defaults): stage 1 (2DGS + priors,
# 30k iterations), TSDF mesh, stage 2 (mesh-bound Gaussians, 8k iterations).
name: sugar2d
description: "2D-SuGaR: 2DGS surfels with Metric3D depth/normal priors, TSDF mesh, mesh-Gaussian refinement."
base: sugar2d
tables: {2: 5, 3: 1}  # paper table: row
overrides: {}
