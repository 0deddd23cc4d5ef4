"""Mesh extraction: TSDF fusion of rendered depth, clean-up."""
