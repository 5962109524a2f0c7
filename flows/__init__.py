"""Prefect flows composing tasks/ (a flow decides what to run; it does no work itself)."""
