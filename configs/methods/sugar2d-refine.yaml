# Stage 2 alone, on a stage-1 run's mesh (--pipeline.model.stage1-run RUN).
name: sugar2d-refine
description: "2D-SuGaR stage 2 alone: refine a stage-1 mesh with one thin Gaussian per triangle (--pipeline.model.stage1-run RUN)."
base: sugar2d-refine
overrides: {}
