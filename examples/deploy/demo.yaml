# The loopback demo of the deployment service (`vista deploy demo`): three MuJoCo simulated robots,
# one per embodiment, two satellites, one host. Everything binds to 127.0.0.1; no multicast.
# Every robot and satellite is its own user (robot-<id>, satellite-<id>); no secret is in this file:
# `vista deploy demo` makes random keys in its work folder at start. For a real fleet run
# `vista deploy keys CONFIG --out DIR` and set `security: {keys_dir: DIR}` (or `password_env` per user).
listen: ["tcp/127.0.0.1:17447"]
connect: ["tcp/127.0.0.1:17447"]
security:
  host_user: host
robots:
  - {id: rm75-1, embodiment: rm75, control_hz: 20, obs_hz: 10}
  - {id: acone-1, embodiment: acone, control_hz: 20, obs_hz: 10}
  - {id: r1pro-1, embodiment: r1pro, control_hz: 20, obs_hz: 10}
satellites:
  - {id: sat-a}
  - {id: sat-b}
model:                      # the satellites' model config; for a trained checkpoint:
  kind: scripted            #   kind: vista, registry: example-data/registry, name: tiny, version: published
  chunk_size: 20
  radius_m: 0.02
  period_s: 4.0
ensemble: {mode: act, m: 0.01}
timing:
  health_timeout_s: 1.0
  command_timeout_s: 0.5
  lead_s: 0.05
  stale_s: 0.25
safety:
  workspace_min: [-0.2, -0.8, 0.05]
  workspace_max: [1.0, 0.8, 1.6]
  max_step_m: 0.03
  max_step_rad: 0.15
  gripper_min_m: 0.0
  gripper_max_m: 0.1
