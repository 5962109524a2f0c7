# The pipeline image: the project and its locked environment (Prefect worker, Ray head/worker,
# `vista` CLI). Build from the repository root: docker build -f docker/Dockerfile -t vista-pipeline .
FROM python:3.12-slim-bookworm

RUN apt-get update \
 && apt-get install -y --no-install-recommends ffmpeg libosmesa6 libegl1 git gcc libc6-dev \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/vista
COPY pyproject.toml README.md ./
COPY requirements/ requirements/
COPY vista_core/ vista_core/
COPY vista_cli/ vista_cli/
COPY robots/ robots/
COPY tasks/ tasks/
COPY flows/ flows/
COPY deployments/ deployments/
RUN pip install --no-cache-dir -c requirements/lock.txt -e . \
 && VISTA_NATIVE_DIR=/opt/vista-native python -m vista_core.replay.native

ENV MUJOCO_GL=osmesa \
    VISTA_NATIVE_DIR=/opt/vista-native \
    PREFECT_SERVER_ANALYTICS_ENABLED=false
ENTRYPOINT []
CMD ["vista", "--help"]
