"""Scores of paper §3.3 as pure maths (no MuJoCo): the curves, continuity, aggregation, re-scoring."""
