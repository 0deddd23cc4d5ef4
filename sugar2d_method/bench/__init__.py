"""`sugar2d-bench`: methods × scenes → runs, meshes, metrics, report (paper Tables 1-3 layout)."""
