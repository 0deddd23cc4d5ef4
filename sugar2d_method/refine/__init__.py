"""Stage 2 of sugar2d: thin 3D Gaussians bound to the stage-1 mesh, refined with it (paper §2.2)."""
