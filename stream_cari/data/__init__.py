"""Packaged data files (landmark maps)."""
