# Deployments for a work pool (`prefect deploy --all` from the repository root), for the scaled-out
# setup of docker/compose.yaml. The embedded default is `vista serve` (deployments/serve.py).
name: vista-pipeline
prefect-version: 3.9.4

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: /opt/vista

deployments:
  - name: nightly
    entrypoint: flows/ingest.py:ingest_and_validate
    schedules:
      - cron: "0 2 * * *"
        timezone: UTC
    parameters:
      source: "{{ $VISTA_SOURCE }}"
      catalog: "{{ $VISTA_CATALOG }}"
      compute:
        ray_address: "{{ $VISTA_RAY_ADDRESS }}"
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/rescore.py:rescore
    parameters:
      catalog: "{{ $VISTA_CATALOG }}"
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/export.py:select_and_export
    parameters:
      catalog: "{{ $VISTA_CATALOG }}"
      out: "{{ $VISTA_CATALOG }}-export"
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/vqa.py:build_umi_vqa
    parameters:
      source: "{{ $VISTA_SOURCE }}"
      out: "{{ $VISTA_CATALOG }}-umi-vqa"
      ray_address: "{{ $VISTA_RAY_ADDRESS }}"
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/train.py:train_stage1
    parameters:
      config: "{{ $VISTA_TRAIN_CONFIG }}"
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/train.py:train_stage2
    parameters:
      config: "{{ $VISTA_TRAIN_CONFIG }}"
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/train.py:finetune
    parameters:
      config: "{{ $VISTA_TRAIN_CONFIG }}"
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/publish.py:publish_checkpoint
    parameters:
      registry: "{{ $VISTA_REGISTRY }}"
      name: vista
    work_pool:
      name: vista
  - name: on-demand
    entrypoint: flows/experiment.py:score_controlled
    parameters:
      catalog: "{{ $VISTA_CATALOG }}"
      out: "{{ $VISTA_CATALOG }}-score-controlled"
    work_pool:
      name: vista
