"""Pure numpy/scipy geometry: thin-plate splines, the dense mesh, the caricature, the surround warp."""
