"""The scored catalog: versioned Parquet tables (episodes, scores), atomic and incremental writes,
DuckDB queries."""
