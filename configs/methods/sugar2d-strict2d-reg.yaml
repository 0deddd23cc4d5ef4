# Paper Table 3: strict 2D surfels plus the 2DGS depth-normal and distortion terms in stage 2.
name: sugar2d-strict2d-reg
description: "Table 3: refinement with strict 2D surfels plus the 2DGS depth-normal/distortion terms."
base: sugar2d
tables: {3: 3}  # paper table: row
overrides:
  refine_strict_2d: true
  refine_strict_2d_regularizers: true
