"""Evaluation of checkpoints on tasks (SPEC.md "Evaluation protocol") -> result JSON.

``evaluate(policy, task)`` plays the deterministic policy (action mean) in a fresh ``Go2Env`` of
the task until every env has finished the same number K of episodes, and returns a result dict
(``summary`` from ``metrics.summarize`` plus the full episode table). The protocol:

* at least ``episodes`` completed episodes: K = ceil(episodes / num_envs) from each of the
  ``num_envs`` envs (every env contributes exactly K, however fast it fails);
* seeded: the env (terrain, spawns, commands, noise) is seeded with ``seed`` and the policy is
  deterministic, so the same inputs give byte-identical JSON (``util.json_one_key_per_line``);
* curriculum frozen; env i plays terrain level ``levels[i % len(levels)]``, levels = all rows of
  the terrain grid (0..9) unless given. Tasks on the infinite plane (A1, A2) have one row: every
  env plays level 0 there and ``env_levels`` says so;
* observation noise on or off (default off) and recorded;
* a conditioned policy (239 observations) gets the one-hot of the evaluated task's terrain
  (A1, A2 -> flat, B1 -> rough, B2 -> stairs, C2 -> gap); a 235 policy the plain observation;
* a step is scored with the command and base twist of that step before any reset
  (``Go2Env.t_step_*``); an episode ended by a termination (base contact, or a diverged world:
  non-finite state, runaway speed, solver capacity overflow) is a failure, one ended by the
  time-out is not; ``diverged_episodes`` counts the counted episodes the physics cut short;
* a policy that infers its terrain (``train.models.TerrainInferenceModel``) has its classifier read
  on every step of the counted episodes: ``terrain_inference`` gives the share of those steps it
  named each terrain (``named_share``) and, per terrain level, the share it named the evaluated one
  (``accuracy_by_level``), and ``summary["terrain_accuracy"]`` that share over all levels.

``write_results`` stores ``<out>/<policy>_s<seed>/<task>.json`` (what ``report.load_results``
reads) and ``<out>/summary.json``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from newton_go2 import tasks as T
from newton_go2.evaluate.metrics import EVAL_TASKS, THRESHOLDS, EpisodeAccumulator, stored_episode_table, summarize
from newton_go2.kernels.terms import obs_dim as env_obs_dim
from newton_go2.util import atomic_write_json, atomic_write_text, json_one_key_per_line

CHECK_EVERY = 50
"""Policy steps between completion checks (each is one host sync)."""
STEP_MARGIN = CHECK_EVERY
"""Steps allowed past K * max_episode_length before the evaluation is declared stuck."""
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
"""Policy names usable as a folder name."""


def num_terrain_rows(env_kwargs: dict | None = None) -> int:
    """Rows (difficulty levels) of the terrain grid a heightfield task gets (10 unless overridden)."""
    from newton_go2.scenes.terrain import TerrainCfg

    default = {f.name: f.default for f in dataclasses.fields(TerrainCfg)}["num_rows"]
    return int(((env_kwargs or {}).get("terrain") or {}).get("num_rows", default))


def levels_per_env(num_envs: int, levels: Sequence[int] | None = None, num_rows: int = 10) -> list[int]:
    """Terrain level of each env: env i -> ``levels[i % len(levels)]``, levels = 0..num_rows-1 by default.

    Every level gets floor or ceil of num_envs / len(levels) envs.
    """
    levels = list(range(num_rows)) if levels is None else [int(v) for v in levels]
    if not levels:
        raise ValueError("levels: need at least one level")
    bad = [v for v in levels if not 0 <= v < num_rows]
    if bad:
        raise ValueError(f"levels {bad} out of range: the terrain has levels 0..{num_rows - 1}")
    return [levels[i % len(levels)] for i in range(int(num_envs))]


def env_task_cfg(policy_obs_dim: int, task: str, overrides: dict | None = None) -> T.TaskCfg:
    """The task config of the env that evaluates a policy with ``policy_obs_dim`` observations on ``task``.

    235 -> the plain task; 239 (conditioned) -> the task with ``conditioned=True``, so the env
    appends the one-hot of the task's terrain. Any other size is a one-line ValueError.
    ``overrides`` (e.g. ``{"episode_length_s": 0.4}`` for tests) go through ``tasks.with_overrides``
    (unknown keys refused); an int given for a float field is converted.
    """
    if task not in EVAL_TASKS:
        raise ValueError(f"unknown evaluation task {task!r}; allowed: {', '.join(EVAL_TASKS)}")
    cfg = T.load_task(task)
    plain, conditioned = env_obs_dim(False), env_obs_dim(True)
    if policy_obs_dim == conditioned:
        cfg = dataclasses.replace(cfg, conditioned=True)
    elif policy_obs_dim != plain:
        raise ValueError(f"policy observation size {policy_obs_dim} does not fit task {task}: its env gives "
                         f"{plain} observations ({conditioned} with the terrain one-hot)")  # fmt: skip
    if overrides:
        fixed = {}
        for key, value in overrides.items():
            current = getattr(cfg, key, None)
            is_int = isinstance(value, int) and not isinstance(value, bool)
            fixed[key] = float(value) if isinstance(current, float) and is_int else value
        cfg = T.with_overrides(cfg, fixed)
    return cfg


def load_eval_policy(path, device: str = "cpu"):
    """``train.policy.load_policy`` (one-line ValueErrors); the name the scripts under results/ use."""
    from newton_go2.train.policy import load_policy

    return load_policy(path, device)


def resolve_checkpoint(path) -> Path:
    """A checkpoint file, or the latest ``model_<it>.pt`` of a run folder."""
    from newton_go2.train.run import latest_checkpoint

    path = Path(path)
    if path.is_dir():
        found = latest_checkpoint(path)
        if found is None:
            raise ValueError(f"no model_<iteration>.pt checkpoint in {path}")
        return found
    return path


def _actor_device(policy) -> torch.device | None:
    params = list(policy.actor.parameters())
    return params[0].device if params else None


def evaluate(policy, task: str, *, episodes: int = 1024, num_envs: int | None = None, device: str = "cpu",
             seed: int = 0, levels: Sequence[int] | None = None, obs_noise: bool = False,
             env_kwargs: dict | None = None, task_cfg_overrides: dict | None = None,
             policy_name: str | None = None, checkpoint=None,
             progress: Callable[[int, int], None] | None = None) -> dict:  # fmt: skip
    """Evaluate ``policy`` on ``task`` (SPEC.md "Evaluation protocol"); returns the result dict.

    Args:
        policy: a ``train.policy.Policy`` (on ``device``) or a checkpoint path / run folder.
        task: A1, A2, B1, B2 or C2.
        episodes: least number of completed episodes; K = ceil(episodes / num_envs) per env.
        num_envs: parallel envs (default min(episodes, 1024)).
        device: ``cpu`` or ``cuda:N``.
        seed: seeds the env (terrain, spawns, commands, observation noise).
        levels: terrain levels to spread the envs over (default every row, 0..9).
        obs_noise: observation noise as in training (default off).
        env_kwargs: extra ``Go2Env`` arguments (``terrain``, ``sim`` overrides).
        task_cfg_overrides: changes of the task config (e.g. ``{"episode_length_s": 0.4}``);
            recorded, and the result is then not a protocol number.
        policy_name: name of the policy in the result (default the checkpoint's task).
        checkpoint: the checkpoint path to record when ``policy`` is a loaded ``Policy``.
        progress: called as ``progress(episodes_done, episodes_total)`` at every completion check.

    Raises ValueError for bad arguments or a policy whose observation size does not fit, and
    RuntimeError if the envs do not finish their episodes in K * max_episode_length steps.
    """
    from newton_go2.env.go2_env import Go2Env

    if isinstance(policy, (str, Path)):
        checkpoint = resolve_checkpoint(policy)
        policy = load_eval_policy(checkpoint, device)
    if policy.conditioned != (policy.obs_dim == env_obs_dim(True)):
        raise ValueError(f"checkpoint infos are inconsistent: conditioned={policy.conditioned} with "
                         f"obs_dim {policy.obs_dim}")  # fmt: skip
    cfg = env_task_cfg(policy.obs_dim, task, task_cfg_overrides)
    if getattr(policy, "history_len", 0):  # the actor reads the proprioceptive history group
        cfg = dataclasses.replace(cfg, history_len=policy.history_len)
    request = eval_request(policy, task, episodes=episodes, num_envs=num_envs, device=device, seed=seed,
                           levels=levels, obs_noise=obs_noise, env_kwargs=env_kwargs,
                           task_cfg_overrides=task_cfg_overrides, policy_name=policy_name,
                           checkpoint=checkpoint)  # fmt: skip
    n, episodes, level_set = request["num_envs"], request["episodes_requested"], request["levels"]
    env_kwargs = request["env_kwargs"]
    k = math.ceil(episodes / n)
    rows = 1 if cfg.terrain_types == ("plane",) else num_terrain_rows(env_kwargs)
    # the plane has a single row: every requested level plays (and is recorded as) level 0 there
    wanted = levels_per_env(n, level_set, num_terrain_rows(env_kwargs))

    with contextlib.closing(Go2Env(cfg, n, device, seed, obs_noise=obs_noise, levels=wanted, **env_kwargs)) as env:
        actor_dev = _actor_device(policy)
        if actor_dev is not None and torch.device(actor_dev) != torch.device(env.device):
            raise ValueError(f"the policy is on {actor_dev} but the env on {env.device}; load it on the same device")
        env_levels = env.t_terrain_level.to(torch.int64).clone()
        if env.terrain.num_rows != rows or env_levels.tolist() != [min(v, rows - 1) for v in wanted]:
            raise RuntimeError(f"env levels {env_levels.tolist()} differ from the requested {wanted}")
        terrain = T.TERRAIN_OF_TASK[task] if cfg.conditioned else None
        if cfg.conditioned:
            import warp as wp

            ids = wp.to_torch(env.terrain_id).tolist()
            if set(ids) != {T.TERRAIN_IDS.index(terrain)}:
                raise RuntimeError(f"env terrain ids {sorted(set(ids))} are not {terrain!r} for task {task}")

        acc = EpisodeAccumulator(n, k, THRESHOLDS[task], device=env.device, dt=env.dt, levels=env_levels)
        steps, diverged, named = _play_episodes(env, policy, acc, k, task, progress, env_levels, rows)
        if not torch.equal(env.t_terrain_level.to(torch.int64), env_levels):
            raise RuntimeError("terrain levels changed during evaluation: the curriculum is not frozen")
        table = acc.episode_table()
        summary, inference = summarize(table), {}
        if named is not None:  # the classifier's reading of the terrain, over the counted steps
            true = T.TERRAIN_IDS.index(T.TERRAIN_OF_TASK[task])
            share = (named.sum(0) / named.sum()).tolist()
            summary["terrain_accuracy"] = share[true]
            # per terrain level: where along the curriculum it misnames the terrain
            right, seen = named[:, true].tolist(), named.sum(1).tolist()
            by_level = {str(lv): r / total for lv, (r, total) in enumerate(zip(right, seen)) if total}
            inference = {"terrain_inference": {"terrain": T.TERRAIN_IDS[true], "accuracy_by_level": by_level,
                                               "named_share": dict(zip(T.TERRAIN_IDS, share))}}  # fmt: skip
        return {
            **request, "conditioned": bool(cfg.conditioned), "terrain": terrain, "episodes_per_env": k,
            "env_levels": env_levels.tolist(), "terrain_rows": rows, "device": env.device,
            "max_episode_length": env.max_episode_length, "env_steps": steps, "diverged_episodes": int(diverged),
            "thresholds": dataclasses.asdict(THRESHOLDS[task]), "summary": summary, **inference,
            "episodes": stored_episode_table(table),
        }  # fmt: skip


def _play_episodes(env, policy, acc: EpisodeAccumulator, k: int, task: str, progress, env_levels: torch.Tensor,
                   rows: int) -> tuple[int, torch.Tensor, torch.Tensor | None]:  # fmt: skip
    """Step until every env has finished ``k`` episodes; returns the steps taken, the counted
    episodes the physics cut short (diverged) and, for an actor with a terrain classifier, how
    many counted steps it named each terrain on each terrain level (``rows x TERRAIN_IDS``, the
    envs' levels ``env_levels``; else None)."""
    total = env.num_envs * k
    max_steps = k * env.max_episode_length + STEP_MARGIN
    diverged = torch.zeros((), dtype=torch.int64, device=env.device)
    classifier = getattr(policy.actor, "classifier", None)
    named, logits = None, []
    with contextlib.ExitStack() as scope, torch.inference_mode():
        if classifier is not None:  # the logits the actor's own forward computes (a hook, no second pass)
            named = torch.zeros(rows, len(T.TERRAIN_IDS), dtype=torch.int64, device=env.device)
            scope.callback(classifier.register_forward_hook(lambda _m, _args, out: logits.append(out)).remove)
        steps = 0
        obs = env.get_observations()
        while True:
            actions = policy(obs)
            if named is not None:  # counted episodes only, masked and added up by level on the device: no host sync
                counted = (acc.episodes_done < k).unsqueeze(-1)
                said = torch.nn.functional.one_hot(logits.pop().argmax(-1), len(T.TERRAIN_IDS)) * counted
                named.index_add_(0, env_levels, said)
            obs, _, dones, _ = env.step(actions)
            steps += 1
            diverged += (dones & (acc.episodes_done < k) & (env.t_diverged != 0)).sum()
            acc.step(cmd=env.t_step_commands, lin_vel_b=env.t_step_lin_vel, ang_vel_b=env.t_step_ang_vel,
                     done=dones, failed=dones & (env.t_terminated != 0))  # fmt: skip
            if steps % CHECK_EVERY == 0 or steps >= max_steps:
                done = int(acc.episodes_done.clamp(max=k).sum())  # one host sync
                if progress is not None:
                    progress(done, total)
                if done == total:
                    return steps, diverged, named
                if steps >= max_steps:
                    raise RuntimeError(f"{task}: only {done}/{total} episodes finished after {steps} steps (K={k} "
                                       f"episodes of at most {env.max_episode_length} steps per env)")  # fmt: skip


def eval_request(policy, task: str, *, episodes: int = 1024, num_envs: int | None = None, device: str = "cpu",
                 seed: int = 0, levels: Sequence[int] | None = None, obs_noise: bool = False,
                 env_kwargs: dict | None = None, task_cfg_overrides: dict | None = None,
                 policy_name: str | None = None, checkpoint=None) -> dict:  # fmt: skip
    """What an evaluation of a loaded ``policy`` is asked to do, checked and with its defaults
    filled (``evaluate``'s arguments): the settings its result records and is recognised by."""
    episodes = int(episodes)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    n = min(episodes, 1024) if num_envs is None else int(num_envs)
    if n < 1:
        raise ValueError(f"num_envs must be >= 1, got {n}")
    name = policy_name or policy.task
    if not NAME_RE.fullmatch(name):
        raise ValueError(f"policy name {name!r} is not usable as a folder name (letters, digits, . _ -)")
    env_kwargs = dict(env_kwargs or {})
    for key in ("obs_noise", "levels"):
        if key in env_kwargs:
            raise ValueError(f"env_kwargs must not set {key!r}; it is an argument of evaluate")
    return {
        "policy": name, "seed": int(policy.seed), "task": task,
        "checkpoint": None if checkpoint is None else str(checkpoint), "iteration": int(policy.iteration),
        "policy_task": policy.task, "obs_dim": int(policy.obs_dim), "eval_seed": int(seed), "num_envs": n,
        "episodes_requested": episodes, "obs_noise": bool(obs_noise), "device": str(device),
        "levels": list(range(num_terrain_rows(env_kwargs))) if levels is None else [int(v) for v in levels],
        "task_cfg_overrides": dict(task_cfg_overrides or {}), "env_kwargs": env_kwargs,
    }  # fmt: skip


def stored_result(out_dir, request: dict) -> dict | None:
    """The result under ``out_dir`` made with exactly ``request``'s settings (``eval_request``),
    else None. Evaluation is deterministic, so such a file is what evaluating again would write."""
    path = result_path(out_dir, request)
    try:
        obj = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return obj if _is_result(obj) and all(obj.get(k) == v for k, v in request.items()) else None


def result_path(out_dir, result: dict) -> Path:
    """``<out>/<policy>_s<seed>/<task>.json``."""
    return Path(out_dir) / f"{result['policy']}_s{result['seed']}" / f"{result['task']}.json"


def _is_result(obj) -> bool:
    return isinstance(obj, dict) and all(k in obj for k in ("policy", "seed", "task", "summary"))


def write_results(results: Sequence[dict], out_dir) -> list[Path]:
    """Write each result to ``<out>/<policy>_s<seed>/<task>.json`` and rebuild ``<out>/summary.json``.

    summary.json lists {policy, seed, task, iteration, checkpoint, path, summary} of every result
    file in ``<out>/*/`` (this call's and earlier ones'), sorted by policy, seed and task, so it
    always matches the folder. All writes are atomic. Returns the paths written (summary last).
    """
    out = Path(out_dir)
    paths, seen = [], {}
    for r in results:
        if not NAME_RE.fullmatch(str(r["policy"])):
            raise ValueError(f"policy name {r['policy']!r} is not usable as a folder name")
        path = result_path(out, r)
        if path in seen:
            raise ValueError(f"two results for {path.relative_to(out)} (policy {r['policy']}, seed {r['seed']}, "
                             f"task {r['task']})")  # fmt: skip
        seen[path] = r
    for path, r in seen.items():
        paths.append(atomic_write_text(path, json_one_key_per_line(r)))
    entries = []
    for path in sorted(out.glob("*/*.json")):
        try:
            obj = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if _is_result(obj):
            entries.append({"policy": obj["policy"], "seed": obj["seed"], "task": obj["task"],
                            "iteration": obj.get("iteration"), "checkpoint": obj.get("checkpoint"),
                            "path": str(path.relative_to(out)), "summary": obj["summary"]})  # fmt: skip
    order = {t: i for i, t in enumerate(EVAL_TASKS)}
    entries.sort(key=lambda e: (str(e["policy"]), e["seed"], order.get(e["task"], len(order)), str(e["task"])))
    paths.append(atomic_write_json(out / "summary.json", entries))
    return paths
