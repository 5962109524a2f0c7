"""Prefect deployment definitions: schedules, parameters, work pools."""
