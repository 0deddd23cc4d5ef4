"""Stage 1 of 2D-SuGaR: prior-guided 2DGS surfels."""
