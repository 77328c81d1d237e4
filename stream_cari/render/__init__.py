"""OpenGL rendering through moderngl: the only package that imports it."""
