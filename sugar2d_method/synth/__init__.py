"""Synthetic benchmark scenes with exact ground truth (bundled meshes, real photo textures)."""
