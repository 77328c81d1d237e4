"""Pure numpy colour: the skin-colour model (eq. 9-10), the kept face texture and its fill (eq. 11-12)."""
