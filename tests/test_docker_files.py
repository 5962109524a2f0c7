"""The scale-out files parse and take their settings from environment variables (no Docker here)."""

import re
from pathlib import Path

import yaml

DOCKER = Path(__file__).resolve().parents[1] / "docker"


def test_compose_services_and_env_configuration():
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert set(compose["services"]) == {"postgres", "prefect-server", "ray-head", "ray-worker", "worker", "deploy-host", "satellite"}
    assert {n for n, sv in compose["services"].items() if "deploy" in sv.get("profiles", [])} == {"deploy-host", "satellite"}
    text = (DOCKER / "compose.yaml").read_text()
    used = set(re.findall(r"\$\{([A-Z_]+)", text))
    example = {line.split("=")[0] for line in (DOCKER / ".env.example").read_text().splitlines() if "=" in line and not line.startswith("#")}
    assert used <= example, used - example  # every setting is documented in the example environment
    server = compose["services"]["prefect-server"]["environment"]["PREFECT_API_DATABASE_CONNECTION_URL"]
    assert server.startswith("postgresql+asyncpg://") and "${POSTGRES_PASSWORD}" in server
    worker = compose["services"]["worker"]["environment"]
    assert worker["VISTA_RAY_ADDRESS"] == "ray-head:6379" and worker["PREFECT_API_URL"].endswith("/api")
    # Ray's prestarted idle workers carry no runtime env, so the pipeline's tasks never use them (README)
    assert all(compose["services"][n]["environment"]["RAY_prestart_worker_first_driver"] == "0"
               for n in ("ray-head", "ray-worker"))
    # Ray's token authentication: every node and the driver hold the one token, and none starts without it
    assert all(compose["services"][n]["environment"]["RAY_AUTH_TOKEN"].startswith("${RAY_AUTH_TOKEN:?")
               for n in ("ray-head", "ray-worker", "worker"))


def test_dockerfile_installs_from_the_lock():
    text = (DOCKER / "Dockerfile").read_text()
    assert "python:3.12" in text and "-c requirements/lock.txt" in text and "ffmpeg" in text


def test_prefect_yaml_deployments_point_at_real_flows():
    import importlib

    spec = yaml.safe_load((DOCKER.parent / "deployments" / "prefect.yaml").read_text())
    for dep in spec["deployments"]:
        path, func = dep["entrypoint"].split(":")
        module = importlib.import_module(path.removesuffix(".py").replace("/", "."))
        flow = getattr(module, func)
        assert callable(flow)
        assert dep["work_pool"]["name"] == "vista"
        # every parameter the file sets is a top-level parameter of the flow (nested: a field of its group)
        props = flow.parameters.properties
        for key, value in (dep.get("parameters") or {}).items():
            assert key in props, (dep["entrypoint"], key)
            if isinstance(value, dict):
                ref = props[key]["$ref"].rsplit("/", 1)[-1]
                assert set(value) <= set(flow.parameters.definitions[ref]["properties"]), (dep["entrypoint"], key)
