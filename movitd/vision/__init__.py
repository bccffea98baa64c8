"""Marker geometry, detection and pose: image in, object poses in the camera frame out."""
