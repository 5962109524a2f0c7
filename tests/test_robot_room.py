"""Homes with room: every arm of every shipped robot can move >= 0.15 m (we aim for 0.20 m) from
its home TCP along +-x, +-y, +-z at home orientation -- quasi-static IK with the replay's own
limits and collision avoidance, 1 mm steps, stopped when the IK misses by more than 5 mm, a
self-collision pair comes within 5 mm or the arm turns singular (``vista_core.replay.room``) --
and ``vista robots show --json`` reports it per arm as ``room_m``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import robots
from vista_core.replay.room import DIRECTIONS, room

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", ["rm75", "acone", "r1pro"])
def test_every_arm_has_room_in_every_direction(name):
    emb = robots.load(name)
    for arm in emb.arms:
        r = room(emb, arm, step_m=0.001, max_m=0.20)
        assert set(r.room_m) == set(DIRECTIONS)
        assert r.least >= 0.15, (arm, r.room_m, r.limit)
        print(name, arm, {k: round(v, 3) for k, v in r.room_m.items()}, r.limit)


def test_robots_show_reports_room_per_arm_and_the_paper_home_is_kept():
    vista = str(Path(sys.executable).parent / "vista")
    proc = subprocess.run([vista, "robots", "show", "acone", "--json"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d["homes"] == ["default", "paper"]
    for arm in d["arms"]:
        assert set(arm["room_m"]) == set(DIRECTIONS) and min(arm["room_m"].values()) >= 0.15, arm
    paper = json.loads(subprocess.run([vista, "robots", "show", "acone", "--home", "paper", "--json"], capture_output=True,
                                      text=True, timeout=600).stdout)
    # the authors' folded home: little room backwards and down (the reason for ours)
    assert min(paper["arms"][0]["room_m"]["-x"], paper["arms"][0]["room_m"]["-z"]) < 0.10, paper["arms"][0]["room_m"]
