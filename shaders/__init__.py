"""GLSL sources of the renderer, installed as package data (see README.md here)."""
