"""Frame sources and sinks: cameras, video files (PyAV), images."""
