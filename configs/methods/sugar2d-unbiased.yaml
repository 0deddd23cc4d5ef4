# Not in the paper: stage 1 without 2DGS's screen-space filter and with layered (fuzzy z-buffer)
# compositing 3 pixel footprints deep, which remove the two causes of the inward surface bias
# (benchmarks/RESULTS.md, surface bias). Stage 2 stays the paper's: its layered option was measured
# with strict 2D surfels only (sugar2d-layered). The layers cost about twice the compositing time,
# and without the filter densification clones far more (runaway with masks' scaled schedule).
name: sugar2d-unbiased
description: "sugar2d with unbiased stage-1 rendering: no surfel filter, layered compositing 3 px deep (slower)."
base: sugar2d
overrides:
  pipeline.model.surfel_lowpass: none
  pipeline.model.layer_tolerance_px: 3.0
