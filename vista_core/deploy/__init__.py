"""Deployment service over Zenoh: robots <-> host (router, orchestration, ensembling) <-> satellites.

Modules: :mod:`protocol` (wire schemas, key expressions), :mod:`session` (Zenoh configuration,
authentication, access control), :mod:`robot_node` (the robot side: observations, command
queryable, safety clamp, queue), :mod:`policies` (policies a satellite can run), :mod:`satellite`
(compute-node daemon), :mod:`ensemble` (temporal ensembling), :mod:`host` (router, assignment,
health, routing of commands), :mod:`config` (the deployment YAML).
"""
