"""Replay of UMI trajectories on an embodiment in MuJoCo with mink IK (SPEC §5)."""
