# Not in the paper: the stage-2 settings that measured best on the bundled bunny at the stage-1 mesh's
# full resolution (benchmarks/RESULTS.md, stage 2: refined beats stage 1 on Chamfer, F@1%, F@0.5%;
# one scene, small margins). Strict 2D surfels with the footprint filter, layered compositing,
# vertices along their normals, the mask-rgb loss and a fixed background.
name: sugar2d-layered
description: "sugar2d with the measured stage-2 alternative: strict 2D, coverage filter, layered compositing 2.7 px deep, normal vertex motion (one scene)."
base: sugar2d
overrides:
  refine_strict_2d: true
  refine_surfel_lowpass: coverage
  refine_layer_tolerance_px: 2.7  # measured as the relative depth 0.007 at the bunny's focal length 386 px
  refine_vertex_motion: normal
  refine_mask_rgb_loss: true
  refine_background_mode: fixed
