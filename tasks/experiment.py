"""Tasks of the score-controlled experiment: thin wrappers over :mod:`vista_core.experiment`, the
export and training tasks. Each stage leaves its result under the experiment folder and a re-run
re-uses it when its inputs are the same (the exports by their episode lists, the training runs by
the registry, the rollouts by checkpoint and rollout settings)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from prefect import task
from prefect.cache_policies import NO_CACHE

from vista_core import atomic
from vista_core.catalog.store import Catalog
from vista_core.experiment.subsets import Split, require_single_arm, scored_on, split


@task(name="experiment-subsets", cache_policy=NO_CACHE)
def choose_subsets(catalog: str, embodiment: str, n: int, n_heldout: int, seed: int, replicates: int = 1) -> tuple[Split, str | None]:
    cat = Catalog(catalog, create=False)
    eps, sv = scored_on(cat, embodiment)
    require_single_arm(cat, eps)
    return split(eps, n, n_heldout, seed, replicates), sv


@task(name="experiment-heldout-starts", cache_policy=NO_CACHE)
def heldout_starts(heldout) -> list:
    """The held-out episodes read back (with the settings they were ingested with) as rollout starts."""
    from tasks.validation import _selected_episodes
    from vista_core.episode import LoadFailure
    from vista_core.experiment.evaluate import rollout_start
    from vista_core.synth.truth import load_truth

    source = {s.episode_id: s.source for s in heldout}
    starts = []
    for item in _selected_episodes(heldout):
        if isinstance(item, LoadFailure):
            raise RuntimeError(f"held-out episode {item.episode_id} can no longer be read: {item.code}: {item.detail}")
        starts.append(rollout_start(item, load_truth(source[item.episode_id], item.episode_id)))
    order = {s.episode_id: i for i, s in enumerate(heldout)}
    return sorted(starts, key=lambda s: order[s.episode_id])


def _ids(selected) -> list[str]:
    return [s.episode_id for s in selected]


@task(name="experiment-export", cache_policy=NO_CACHE)
def export_subset(selected, out: str, fps: int, record: dict[str, Any]) -> str:
    """The subset as a LeRobot v3 dataset at ``out`` (re-used when it holds exactly these episodes)."""
    from tasks.validation import export_lerobot

    sel = Path(out) / "meta" / "vista_selection.json"
    if sel.is_file():
        old = json.loads(sel.read_text())
        if sorted(e["episode_id"] for e in old.get("episodes", [])) == sorted(_ids(selected)) and not old.get("skipped"):
            return out
        raise RuntimeError(f"{out} holds another selection; remove it or use a new --out")
    res = export_lerobot.fn(selected, out, fps, record)
    if res["skipped"]:
        raise RuntimeError(f"{out}: {len(res['skipped'])} episodes could not be exported: "
                           + "; ".join(f"{k}: {v}" for k, v in list(res["skipped"].items())[:3]))
    if len(res["datasets"]) != 1:
        raise RuntimeError(f"the subset exported as {len(res['datasets'])} datasets (mixed arm layouts); the experiment needs one")
    return res["dataset"]


@task(name="experiment-train", cache_policy=NO_CACHE)
def train_subset(cfg: dict[str, Any]) -> dict[str, Any]:
    from tasks.train import run_training
    from vista_core.learn.config import TrainConfig

    return run_training(TrainConfig.model_validate(cfg))


@task(name="experiment-rollouts", cache_policy=NO_CACHE)
def rollouts(checkpoint: str, embodiment: str, starts, *, fps: float, ticks: int, replan: int, seed: int, device: str,
             cache_dir: str, label: str) -> list[dict[str, Any]]:
    """The policy's rollouts from every start; re-used from ``cache_dir`` for the same checkpoint and settings."""
    from vista_core.experiment.evaluate import evaluate_policy
    from vista_core.learn.policy import VistaPolicy
    from vista_core.progress import progress

    meta = json.loads((Path(checkpoint) / "checkpoint.json").read_text())
    key = hashlib.sha256(json.dumps({"weights": meta["weights_sha256"], "embodiment": embodiment, "fps": fps, "ticks": ticks,
                                     "replan": replan, "seed": seed, "starts": [s.episode_id for s in starts]},
                                    sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"{label}-{key}.json"
    if path.is_file():
        return json.loads(path.read_text())
    from robots.sim_robot import MujocoSimRobot

    policy = VistaPolicy(checkpoint, device=device)
    bar = iter(progress(range(len(starts)), total=len(starts), desc=f"rollouts {label}", unit="rollout"))
    rows = evaluate_policy(policy, lambda s: MujocoSimRobot(embodiment, control_hz=fps, seed=s), starts, fps=fps, ticks=ticks,
                           replan=replan, seed=seed, on_rollout=lambda i: next(bar, None))
    atomic.write_text(path, json.dumps(rows))
    return rows


@task(name="experiment-cross-embodiment", cache_policy=NO_CACHE)
def cross_embodiment(catalog: str, score_version: str | None, subsets: dict[str, list], robots: list[str]) -> dict[str, dict[str, list[float]]]:
    """S of each subset's episodes on each of ``robots``: the catalog's where it scored them, a
    fresh replay (default settings) where it did not."""
    from tasks.validation import _selected_episodes
    from vista_core.catalog.query import using
    from vista_core.episode import LoadFailure

    cat = Catalog(catalog, create=False)
    out: dict[str, dict[str, list[float]]] = {}
    for robot in robots:
        out[robot] = {}
        for name, sel in subsets.items():
            hashes = [s.content_hash for s in sel]
            rows = using(cat, lambda con: con.execute(
                "SELECT content_hash, S FROM scores WHERE embodiment = ? AND score_version = ? AND S IS NOT NULL",
                [robot, score_version]).fetchall())
            have = {h: s for h, s in rows}
            vals = [float(have[h]) for h in hashes if h in have]
            missing = [s for s in sel if s.content_hash not in have]
            if missing:
                import robots as robot_models
                from vista_core.replay.engine import ReplayParams, score_episode

                emb = robot_models.load(robot)
                vals += [float(score_episode(ep, emb, ReplayParams()).S) for ep in _selected_episodes(missing)
                         if not isinstance(ep, LoadFailure)]
            out[robot][name] = vals
    return out
