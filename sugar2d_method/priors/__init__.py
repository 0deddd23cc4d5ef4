"""Monocular depth/normal priors: per-image scale correction against SfM points."""
