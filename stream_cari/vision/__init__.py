"""Perception with OpenCV: face detection, landmarks, tracking."""
