# Paper Table 3: refinement with strict 2D surfels on the triangles (relaxed 3D is sugar2d itself).
name: sugar2d-strict2d
description: "Table 3: refinement with strict 2D surfels on the triangles."
base: sugar2d
tables: {3: 2}  # paper table: row
overrides:
  refine_strict_2d: true
