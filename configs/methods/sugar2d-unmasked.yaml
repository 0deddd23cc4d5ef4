# Not in the paper: stage 1 for photos without masks (an object on the ground, sky behind it), the
# combination that measured best on the two path-traced scenes at 1000 iterations
# (benchmarks/RESULTS.md, surface bias: the learned sky under the photometric init): the unbiased
# rendering (sugar2d-unbiased), the prior-depth samples placed by the photos (plane sweep), and a
# learned sky with the prior's sky alpha term, so that no surfel has to draw the sky and a floater
# in front of it costs loss. Against sugar2d-unbiased: F@0.5% +0.01 / +0.03, the ground 38-50%
# flatter, the offset 0.05-0.09 px smaller; slower (the layers, and a 1-2 minute plane sweep).
# The mesh keeps every component a training view sees, not only the largest (RESULTS, realistic
# scenes: what the largest-component clean-up cuts off): object completeness at the oracle's.
# A short run follows 2DGS's position learning-rate curve up to its end instead of stretching the
# whole decay over it (RESULTS, realistic scenes: the position learning rate of a short run):
# object Chamfer 5% (cow) and 15% (bunny) lower over two seeds each; the cow's ground (removed by
# the default object-only export) came out rougher, the bunny's flatter.
# The scales are held for 100 steps after each opacity reset (RESULTS, surface bias: opacity resets):
# with every surfel at opacity 0.01 the loss grows them, and larger flat surfels sit further inside a
# curved surface; held, the offset is 0.03-0.05 px smaller (cow, bunny), object Chamfer -6% (cow) and
# within the seeds' spread (bunny), and the resets still clear the bunny's floaters.
# A short run densifies twice per pass over the views (`densify-window views` at half a pass; RESULTS,
# surface bias: the plane sweep's own offset): object Chamfer -14% on the bunny over two seeds (the
# seeds spread by 8%), -2% on the cow (within its seeds), the offset the same; 36% more surfels,
# nearly all on the ground and the sky, and about 20% more time. A 30k run keeps the paper's interval.
# The colour layers lie around each pixel's median depth, 6 pixel footprints in front and behind, with
# the surfels in front of that composited in front of the layer (RESULTS, surface bias: where the layer
# lies). A layer behind the nearest hit starts at a nearly transparent surfel in front of the surface,
# which left part of the surface to sort-order blending; that is why 12 px behind the nearest hit had
# beaten 3 px. Against 12 px behind the nearest hit, over two seeds each: the offset 0.040 px (cow) and
# 0.024 px (bunny) smaller, 4-40x the seeds' spread; F@0.5% the same (cow) and +0.007 (bunny); the
# object Chamfer +2% on both (within the seeds' spread, higher on both seed-1
# runs); the cow's ground 19% rougher, the bunny's 7% flatter; 8% fewer surfels. On a held-out scene
# (a bone on the ground, one seed) neutral: offset 0.01 px smaller, Chamfer +1%.
# The mesh leaves out the border depth that fewer than 5 views confirm (within 8% of the image's shorter
# side of its edge; RESULTS, realistic scenes: the lip at the edge of the seen ground): where the ground
# runs out of the pictures, the strip seen only near one or two images' borders came out as a raised lip,
# which held half or more of the ground's squared height. Over three scenes and two seeds each, the same
# trained runs fused both ways: the ground 29-63% flatter (0.0045-0.0067 against 0.0080-0.0126; fusing
# the same run twice differs by about 5%), the object's Chamfer within 1.5%, the bunny's completeness
# 2-2.5% worse and its F@1% 0.001-0.002 lower (seen only at the bottom of few views), the cow's and the
# bone's the same.
# The plane sweep's unmoved samples take the correction of the moved samples beside them
# (`init-sweep-fill neighbours`; RESULTS, realistic scenes: filling the sweep's unmoved samples): with
# the lip gone, the ground is 0.0035 / 0.0036 on the bunny over two seeds (0.0051 / 0.0070 without)
# and 0.0049 on the held-out bone (0.0058 / 0.0061), 0.0048 on the cow (0.0045 / 0.0045); the
# objects within the seeds' spread, the offset 0.010-0.015 px smaller on the cow and the bunny.
# Stage 1 adds a multi-view photometric term (`lambda-multiview 0.15`, PGSR's weight, with the patch at
# each pixel's rendered depth; RESULTS, realistic scenes: multi-view photometric consistency): 1 - NCC of
# the rendered surface's 7x7 patches warped into the nearest training photos. Over three scenes and five
# runs: the ground 31-44% flatter (cow 0.0027 / 0.0027 against 0.0048 / 0.0045, bunny 0.0021 / 0.0023
# against 0.0035 / 0.0036, bone 0.0034 / 0.0036 against 0.0049 / 0.0053), below 0.2% of the diagonal on
# all three; the object's Chamfer -9% / -9% (bunny), -1% (cow), +7% / +2% (bone, whose two seeds differ
# by 8%); the offset 0.01-0.02 px deeper on the cow and the bunny, the same on the bone; about the same
# time. A weight of 0.5 was worse on the bunny.
name: sugar2d-unmasked
description: "sugar2d for unmasked photos: unbiased stage-1 rendering, photo-placed depth samples, learned sky with the prior's sky alpha, the mesh's seen components kept, the position learning rate of a short run cut from the paper's curve, the scales held while the opacities regrow after a reset, two densifications per pass over the views, colour layers 6 pixel footprints either side of each pixel's median depth (slower), border depth that few views confirm left out of the mesh, the sweep's unmoved samples corrected by their moved neighbours, a multi-view photometric term on the rendered surface."
base: sugar2d
overrides:
  pipeline.model.surfel_lowpass: none
  pipeline.model.layer_tolerance_px: 6.0
  pipeline.model.layer_anchor: median
  pipeline.model.init_depth_correction: photometric
  pipeline.model.init_sweep_fill: neighbours
  pipeline.model.background_mode: sky
  pipeline.model.lambda_sky_alpha: 0.05  # Street Gaussians' sky opacity weight
  pipeline.model.mesh.keep_seen: true
  pipeline.model.mesh.border: 0.08
  pipeline.model.position_lr_decay: cut
  pipeline.model.density.reset_scale_hold: 100
  pipeline.model.densify_window_passes: 0.5
  pipeline.model.lambda_multiview: 0.15  # PGSR's L_mvrgb weight
