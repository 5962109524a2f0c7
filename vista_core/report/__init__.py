"""Run reports: HTML next to the catalog, markdown for Prefect artifacts."""
