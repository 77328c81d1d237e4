"""Pure numpy/scipy geometry: thin-plate splines, texture, caricature."""
