"""Synthetic UMI episodes (motions, fisheye scene video, faults)."""
