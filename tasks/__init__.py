"""Prefect tasks: thin wrappers over vista_core batch-level calls (no policy decisions here)."""
