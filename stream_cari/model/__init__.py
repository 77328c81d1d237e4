"""Face models and landmark layouts (numpy only)."""
