"""Placeholder package; see README (filled by later pipeline stages)."""
