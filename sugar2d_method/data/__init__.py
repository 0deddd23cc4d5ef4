"""Data loading for sugar2d (datamanager and datasets)."""
