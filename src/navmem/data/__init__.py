"""Data generation: episode samplers, enrichment, validation, the dataset store and loaders."""
