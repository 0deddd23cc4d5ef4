"""Console scripts of sugar2d."""
