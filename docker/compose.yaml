# Scale-out setup: Prefect server on PostgreSQL, a Prefect worker, a Ray head and a Ray worker.
# Everything is configured through environment variables (see docker/.env.example):
#   docker compose -f docker/compose.yaml --env-file docker/.env up -d
# then, once: docker compose -f docker/compose.yaml exec worker prefect deploy --all --prefect-file deployments/prefect.yaml
services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-prefect}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
      POSTGRES_DB: ${POSTGRES_DB:-prefect}
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U ${POSTGRES_USER:-prefect}"]
      interval: 5s
      retries: 20

  prefect-server:
    image: ${VISTA_IMAGE:-vista-pipeline:latest}
    command: prefect server start --host 0.0.0.0 --port 4200
    environment:
      PREFECT_API_DATABASE_CONNECTION_URL: postgresql+asyncpg://${POSTGRES_USER:-prefect}:${POSTGRES_PASSWORD}@postgres:5432/${POSTGRES_DB:-prefect}
      PREFECT_SERVER_API_HOST: 0.0.0.0
    ports: ["${PREFECT_PORT:-4200}:4200"]
    depends_on:
      postgres: {condition: service_healthy}

  ray-head:
    image: ${VISTA_IMAGE:-vista-pipeline:latest}
    command: ray start --head --port=6379 --dashboard-host=0.0.0.0 --num-cpus=${RAY_HEAD_CPUS:-2} --block
    shm_size: 2gb
    environment:
      PREFECT_API_URL: http://prefect-server:4200/api
      RAY_prestart_worker_first_driver: "0"  # idle workers without the runs' runtime env: never used (README)
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN to one secret for the cluster (ray get-auth-token --generate)}
    volumes: ["${VISTA_DATA:-./data}:/data"]

  ray-worker:
    image: ${VISTA_IMAGE:-vista-pipeline:latest}
    command: ray start --address=ray-head:6379 --num-cpus=${RAY_WORKER_CPUS:-4} --block
    shm_size: 2gb
    environment:
      PREFECT_API_URL: http://prefect-server:4200/api
      RAY_prestart_worker_first_driver: "0"
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN}
    volumes: ["${VISTA_DATA:-./data}:/data"]
    depends_on: [ray-head]

  worker:
    image: ${VISTA_IMAGE:-vista-pipeline:latest}
    command: prefect worker start --pool vista --type process
    environment:
      PREFECT_API_URL: http://prefect-server:4200/api
      VISTA_SOURCE: ${VISTA_SOURCE:-/data/raw}
      VISTA_CATALOG: ${VISTA_CATALOG:-/data/catalog}
      VISTA_RAY_ADDRESS: ray-head:6379
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN}  # the driver joins the cluster with it
    volumes: ["${VISTA_DATA:-./data}:/data"]
    depends_on: [prefect-server, ray-head]

  # Deployment service (profile "deploy"): the host (Zenoh router) and a GPU satellite. The
  # deployment YAML (VISTA_DEPLOY_CONFIG, under /data) must listen on tcp/0.0.0.0:7447 and let
  # nodes connect to tcp/deploy-host:7447; passwords through password_env (VISTA_ZENOH_* below).
  deploy-host:
    image: ${VISTA_IMAGE:-vista-pipeline:latest}
    profiles: [deploy]
    command: vista deploy up ${VISTA_DEPLOY_CONFIG:-/data/deploy.yaml}
    environment:
      VISTA_ZENOH_HOST_PASSWORD: ${VISTA_ZENOH_HOST_PASSWORD:?set VISTA_ZENOH_HOST_PASSWORD}
      VISTA_ZENOH_ROBOT_PASSWORD: ${VISTA_ZENOH_ROBOT_PASSWORD:?set VISTA_ZENOH_ROBOT_PASSWORD}
      VISTA_ZENOH_SATELLITE_PASSWORD: ${VISTA_ZENOH_SATELLITE_PASSWORD:?set VISTA_ZENOH_SATELLITE_PASSWORD}
    ports: ["${VISTA_ZENOH_PORT:-7447}:7447"]
    volumes: ["${VISTA_DATA:-./data}:/data"]

  satellite:
    image: ${VISTA_IMAGE:-vista-pipeline:latest}
    profiles: [deploy]
    command: vista deploy satellite --config ${VISTA_DEPLOY_CONFIG:-/data/deploy.yaml} --id ${VISTA_SATELLITE_ID:-sat-a}
    environment:
      VISTA_ZENOH_SATELLITE_PASSWORD: ${VISTA_ZENOH_SATELLITE_PASSWORD:?set VISTA_ZENOH_SATELLITE_PASSWORD}
    volumes: ["${VISTA_DATA:-./data}:/data"]
    deploy:
      resources:
        reservations:
          devices: [{driver: nvidia, count: 1, capabilities: [gpu]}]
    depends_on: [deploy-host]

volumes:
  pgdata: {}
