"""Mesh evaluation: Chamfer/F-score/normal consistency, the DTU protocol, the TSDF oracle."""
