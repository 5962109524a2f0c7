"""Host, satellite and an echo robot in one process on loopback: a bad model configuration is
answered with its reason, recorded, retried later (not in a tight loop), and never fatal."""

from __future__ import annotations

import threading
import time

from vista_core.deploy.config import DeployConfig
from vista_core.deploy.host import CONFIG_RETRY_S, Host
from vista_core.deploy.robot_node import EchoRobot, RobotNode
from vista_core.deploy.satellite import Satellite
from vista_core.deploy.session import open_client


def test_a_refused_configuration_is_recorded_and_retried_later(tmp_path, free_port):
    ep = f"tcp/127.0.0.1:{free_port()}"
    users = {"host": "h", "robot-e1": "r", "satellite-sat": "s"}  # one identity per node (the defaults' names)
    cfg = DeployConfig.model_validate({
        "listen": [ep], "connect": [ep], "security": {"users": {u: {"password": p} for u, p in users.items()}},
        "robots": [{"id": "e1", "embodiment": "echo", "sim": "echo", "control_hz": 50}], "satellites": [{"id": "sat"}],
        "model": {"kind": "vista"},  # neither checkpoint nor registry: the satellite must refuse it
        "timing": {"startup_wait_s": 0.5}, "workdir": str(tmp_path)})
    host = Host(cfg)
    host.start()
    stop = threading.Event()
    sessions = []
    try:
        sat_session = open_client([ep], cfg.credentials("satellite-sat"))
        robot_session = open_client([ep], cfg.credentials("robot-e1"))
        sessions += [sat_session, robot_session]
        sat = Satellite(sat_session, "sat")
        node = RobotNode(robot_session, EchoRobot(["left", "right"]), "e1", control_hz=50, obs_hz=10, safety=cfg.safety)
        threads = [threading.Thread(target=sat.run, args=(stop,), daemon=True), threading.Thread(target=node.run, args=(stop,), daemon=True)]
        for t in threads:
            t.start()
        deadline = time.time() + 10
        while time.time() < deadline and not host.status()["config_errors"]:
            time.sleep(0.1)
        st = host.status()
        assert len(st["config_errors"]) == 1 and "needs 'checkpoint'" in st["config_errors"][0]
        time.sleep(CONFIG_RETRY_S / 2)
        st = host.status()
        assert len(st["config_errors"]) == 1  # no tight retry loop
        assert st["robots"]["e1"]["commands_sent"] == 0 and st["robots"]["e1"]["ticks_without_chunk"] > 0
        assert st["satellites"]["sat"]["alive"] and st["satellites"]["sat"]["assigned"] == []
        time.sleep(CONFIG_RETRY_S / 2 + 1.0)
        assert len(host.status()["config_errors"]) == 2  # asked again after the back-off
    finally:
        stop.set()
        time.sleep(0.2)
        host.stop()
        for s in sessions:
            s.close()
