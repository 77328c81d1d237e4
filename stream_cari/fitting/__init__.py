"""Model fitting and temporal filtering (numpy/scipy only)."""
