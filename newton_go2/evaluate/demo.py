"""The demo: shipped pretrained policies -> a small cross-evaluation -> a report folder.

``run_demo`` loads the policies named by ``<policies_dir>/manifest.json`` (default: the package's
``newton_go2/pretrained/``), evaluates every policy on every task with ``evaluator.evaluate``,
writes the results (``write_results``), builds the report (``report.build_report``: SR/FR heatmaps,
outcome bars, tables), renders one rollout (GIF + PNG still) and adds a "Demo evaluation" note
and a "Rollout" section to ``report.md``. On a CPU the default run is small (few envs and
episodes, shortened episodes, terrain of 2 columns instead of 20) and the report says so; with
``episodes=1024``, 20 s episodes and the full terrain (``--full``) it is the protocol's evaluation.

Output folder (``out_dir``)::

    demo.json                   settings, manifest, timings
    results/<policy>_s<seed>/<task>.json, results/summary.json
    report/report.md, report/tables/, report/figures/ (sr_heatmap.png, outcomes.png, rollout.gif,
                                                        rollout.png, ...)

The folder is built beside ``out_dir`` and swapped in when complete, so a failed or interrupted
demo leaves an earlier report untouched. ``out_dir`` must be absent, empty or an earlier demo's
folder (one with ``demo.json``); anything else is refused.

Manifest (``manifest.json``)::

    {"policies": [{"name": "B1", "task": "B1", "seed": 0, "file": "B1_s0.pt", "iterations": 1500,
                   "train_wall_s": 1234.5, "env_steps": 73728000, "gpu": "NVIDIA H100 80GB HBM3",
                   "git_sha": "...", "command": "newton-go2 train --task B1 ..."}]}

``export_pretrained`` writes a weights-only copy of a training checkpoint (``actor_state_dict``,
``iter``, ``infos``) and adds or updates its manifest entry.
"""

from __future__ import annotations

import io
import json
import math
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from newton_go2.util import atomic_write_bytes, atomic_write_json, atomic_write_text

PRETRAINED_DIR = Path(__file__).resolve().parent.parent / "pretrained"
"""The package's shipped policies: ``manifest.json`` and the weights-only ``*.pt`` it names."""
MANIFEST = "manifest.json"
DEMO_TASKS: tuple[str, ...] = ("A1", "A2", "B1", "B2", "C2")
PROTOCOL_EPISODES = 1024
PROTOCOL_EPISODE_S = 20.0
CPU_TERRAIN = {"num_cols": 2, "border": 2.0}
"""Terrain overrides of the small demo: 2 of the 20 tile columns, 2 m border; same rows (levels) and
difficulties. The full 10 x 20 grid takes ~45 s per env build on a CPU."""
ROLLOUT_STEPS = 100
"""Policy steps of the rollout picture (2 s)."""
REQUIRED_KEYS = ("name", "task", "seed", "file")
OPTIONAL_KEYS = ("iterations", "train_wall_s", "env_steps", "gpu", "git_sha", "command")
ENTRY_KEYS = REQUIRED_KEYS + OPTIONAL_KEYS
CHECKPOINT_KEYS = ("actor_state_dict", "iter", "infos")
"""What a shipped (weights-only) checkpoint holds: no critic, no optimiser state."""
EXPORT_HINT = ("train one with `newton-go2 train` and add it with "
               "newton_go2.evaluate.demo.export_pretrained(<run folder>, <name>, <policies dir>) "
               "(see newton_go2/pretrained/README.md), or pass --policies DIR")  # fmt: skip


class NoPoliciesError(ValueError):
    """The policies folder has no manifest.json (e.g. the package ships no trained policy yet)."""


# --- manifest ----------------------------------------------------------------------------------
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def validate_entry(entry, where: str) -> dict:
    """One manifest entry, checked (keys, types); returns a copy. ``where`` names it in errors."""
    from newton_go2 import tasks as T
    from newton_go2.evaluate.evaluator import NAME_RE

    if not isinstance(entry, dict):
        raise ValueError(f"{where}: must be an object with keys {', '.join(REQUIRED_KEYS)}")  # noqa: TRY004
    unknown = [k for k in entry if k not in ENTRY_KEYS]
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r}; allowed: {', '.join(ENTRY_KEYS)}")
    missing = [k for k in REQUIRED_KEYS if k not in entry]
    if missing:
        raise ValueError(f"{where}: missing key {missing[0]!r} (required: {', '.join(REQUIRED_KEYS)})")
    name, task, seed, file = (entry[k] for k in REQUIRED_KEYS)
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ValueError(f"{where}: key 'name' = {name!r} is not usable as a folder name (letters, digits, . _ -)")
    if task not in T.TASKS:
        raise ValueError(f"{where}: key 'task' = {task!r} is not a task; allowed: {', '.join(T.TASKS)}")
    if not _is_int(seed):
        raise ValueError(f"{where}: key 'seed' = {seed!r} must be an integer")
    if not isinstance(file, str) or not file or Path(file).is_absolute() or ".." in Path(file).parts:
        raise ValueError(f"{where}: key 'file' = {file!r} must be a file name relative to the policies folder")
    for key, ok, what in (("iterations", _is_int, "an integer"), ("env_steps", _is_int, "an integer"),
                          ("train_wall_s", _is_num, "a number"), ("gpu", lambda v: isinstance(v, str), "a string"),
                          ("git_sha", lambda v: isinstance(v, str), "a string"),
                          ("command", lambda v: isinstance(v, str), "a string")):  # fmt: skip
        value = entry.get(key)
        if value is not None and not ok(value):
            raise ValueError(f"{where}: key {key!r} = {value!r} must be {what} or null")
    return dict(entry)


def read_manifest(policies_dir=None, *, check_files: bool = True) -> list[dict]:
    """The validated entries of ``<policies_dir>/manifest.json`` (default: the package's pretrained/).

    Every problem is a one-line ValueError naming the bad key or the missing file; no manifest at
    all is a ``NoPoliciesError``.
    """
    folder = Path(PRETRAINED_DIR if policies_dir is None else policies_dir)
    path = folder / MANIFEST
    if not path.is_file():
        if policies_dir is None:
            raise NoPoliciesError(f"no pretrained policies are shipped yet: {path} does not exist; {EXPORT_HINT}")
        raise NoPoliciesError(f"no {MANIFEST} in {folder}: not a policies folder; {EXPORT_HINT}")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not readable JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ValueError(f'{path}: must be an object {{"policies": [...]}}')  # noqa: TRY004 (bad file content)
    unknown = [k for k in data if k != "policies"]
    if unknown:
        raise ValueError(f"{path}: unknown key {unknown[0]!r}; allowed: policies")
    if not isinstance(data.get("policies"), list) or not data["policies"]:
        raise ValueError(f"{path}: key 'policies' must be a non-empty list of policy entries")
    entries, seen = [], {}
    for i, raw in enumerate(data["policies"]):
        label = raw.get("name") if isinstance(raw, dict) and isinstance(raw.get("name"), str) else f"#{i}"
        entry = validate_entry(raw, f"{path}: policy {label}")
        key = (entry["name"], entry["seed"])
        if key in seen:
            raise ValueError(f"{path}: policies #{seen[key]} and #{i} are both {entry['name']} seed {entry['seed']}")
        seen[key] = i
        if check_files and not (folder / entry["file"]).is_file():
            raise ValueError(f"{path}: policy {entry['name']}: file {entry['file']!r} not found in {folder}")
        entries.append(entry)
    return entries


def load_shipped_policy(entry: dict, policies_dir, device: str = "cpu"):
    """Load one manifest entry's policy and check that its checkpoint infos match the entry."""
    from newton_go2.evaluate.evaluator import load_eval_policy

    path = Path(policies_dir) / entry["file"]
    policy = load_eval_policy(path, device)
    if policy.task != entry["task"] or policy.seed != entry["seed"]:
        raise ValueError(f"{path}: the checkpoint is task {policy.task} seed {policy.seed}, the manifest entry "
                         f"{entry['name']} says task {entry['task']} seed {entry['seed']}")  # fmt: skip
    return policy


# --- export ------------------------------------------------------------------------------------
def _run_config(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def export_pretrained(checkpoint, name: str, out_dir, *, command: str | None = None,
                      gpu: str | None = None) -> Path:  # fmt: skip
    """Ship a trained policy: write a weights-only copy of ``checkpoint`` into ``out_dir`` and add
    (or replace: same name and seed) its entry in ``out_dir/manifest.json``, both atomically.

    Args:
        checkpoint: a ``model_<it>.pt`` of ``newton-go2 train`` or a run folder (its latest).
        name: the policy's name in reports (e.g. ``B1``, ``MTL``); the file is ``<name>_s<seed>.pt``.
        out_dir: the policies folder (the package's is ``newton_go2/pretrained``).
        command: the training command line, recorded in the manifest.
        gpu: the GPU it trained on (default: the run folder's config.json).

    The copy holds ``actor_state_dict``, ``iter`` and ``infos`` only (no critic, no optimiser);
    ``iterations`` = iter + 1, ``train_wall_s`` = the checkpoint's wall time (summed over resumed
    chunks, set-up included), ``env_steps`` = iterations x steps per env x envs x ranks and
    ``git_sha`` comes from the run folder's config.json and ``gpu`` names every GPU of its config and
    chunks.jsonl (``util.run_gpus``), when they are there. Returns the path of the copy.
    """
    from newton_go2.evaluate.evaluator import NAME_RE, resolve_checkpoint
    from newton_go2.train.run import RUN_STATE_KEYS, load_checkpoint, with_actor
    from newton_go2.util import run_gpus

    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ValueError(f"name {name!r} is not usable as a folder name (letters, digits, . _ -)")
    src = resolve_checkpoint(checkpoint)
    ckpt = with_actor(load_checkpoint(src))  # a distilled student ships as the actor
    missing = [k for k in CHECKPOINT_KEYS if k not in ckpt]
    infos = ckpt.get("infos") or {}
    if missing or not {"task", "obs_dim"} <= set(infos):
        raise ValueError(f"checkpoint {src} is not a newton-go2 train checkpoint (lacks "
                         f"{missing or sorted({'task', 'obs_dim'} - set(infos))})")  # fmt: skip
    seed = int(infos.get("seed", 0))
    iteration = int(ckpt["iter"])
    config = _run_config(src.parent)
    iterations = iteration + 1
    env_steps = None
    ppo = config.get("ppo") or {}
    if _is_int(ppo.get("num_steps_per_env")) and _is_int(config.get("num_envs")):
        env_steps = iterations * ppo["num_steps_per_env"] * config["num_envs"] * int(config.get("world_size") or 1)
    wall = infos.get("wall_s")
    entry = validate_entry({
        "name": name, "task": infos["task"], "seed": seed, "file": f"{name}_s{seed}.pt", "iterations": iterations,
        "train_wall_s": float(wall) if _is_num(wall) else None, "env_steps": env_steps,
        "gpu": gpu if gpu is not None else (" + ".join(run_gpus(src.parent)) or None),
        "git_sha": config.get("git_sha"), "command": command,
    }, f"manifest entry {name}")  # fmt: skip

    out = Path(out_dir)
    entries = read_manifest(out, check_files=False) if (out / MANIFEST).is_file() else []
    # the training run's online state (curriculum levels, schedule) has no use in a shipped policy
    kept_infos = {k: v for k, v in infos.items() if k not in RUN_STATE_KEYS}
    shipped = {"actor_state_dict": ckpt["actor_state_dict"], "iter": iteration, "infos": kept_infos}
    buf = io.BytesIO()
    torch.save(shipped, buf)
    path = atomic_write_bytes(out / entry["file"], buf.getvalue())
    kept = [e for e in entries if (e["name"], e["seed"]) != (name, seed)]
    at = next((i for i, e in enumerate(entries) if (e["name"], e["seed"]) == (name, seed)), len(kept))
    kept.insert(at, entry)
    atomic_write_json(out / MANIFEST, {"policies": kept})
    return path


# --- demo --------------------------------------------------------------------------------------
def spread_levels(num_envs: int, num_rows: int = 10) -> list[int] | None:
    """Levels for a small evaluation: with fewer envs than rows, ``num_envs`` levels spread evenly
    from the easiest to the hardest (the protocol's default would play only levels 0..num_envs-1);
    None (every row, the protocol) otherwise."""
    if num_envs >= num_rows:
        return None
    if num_envs == 1:
        return [0]
    return sorted({round(i * (num_rows - 1) / (num_envs - 1)) for i in range(num_envs)})


def _prepare_out(out_dir: Path) -> Path:
    """Check ``out_dir`` may be (re)written; return a fresh staging folder beside it."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise ValueError(f"--out {out_dir} is a file, not a folder")
        if any(out_dir.iterdir()) and not (out_dir / "demo.json").is_file():
            raise ValueError(f"--out {out_dir} is not empty and holds no demo.json (not a demo report folder); "
                             "choose another folder")  # fmt: skip
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.staging."))
    umask = os.umask(0)  # mkdtemp makes the folder owner-only; give it what a plain mkdir would
    os.umask(umask)
    os.chmod(stage, 0o777 & ~umask)
    return stage


def _swap_in(stage: Path, out_dir: Path) -> None:
    """Replace ``out_dir`` by the complete ``stage`` folder (the old one is removed after the move)."""
    old = None
    if out_dir.exists():
        old = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.old."))
        os.replace(out_dir, old / "x")
    os.replace(stage, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_still(gif: Path, png: Path, frame: int | None = None) -> Path:
    """One frame of ``gif`` (default the middle one) as a PNG, atomically."""
    from PIL import Image

    with Image.open(gif) as img:
        n = getattr(img, "n_frames", 1)
        img.seek(n // 2 if frame is None else min(max(int(frame), 0), n - 1))
        buf = io.BytesIO()
        img.convert("RGB").save(buf, format="PNG")
    return atomic_write_bytes(png, buf.getvalue())


def _fmt_s(seconds: float) -> str:
    return f"{seconds:g} s"


def demo_note(settings: dict) -> str:
    """The report's "Demo evaluation" paragraph: what was run, with the exact counts."""
    s = settings
    per_pair = s["num_envs"] * s["episodes_per_env"]
    pairs = len(s["policies"]) * len(s["tasks"])
    lines = ["## Demo evaluation\n"]
    if s["small"]:
        lines.append(f"**This is a small demo evaluation, not the benchmark's protocol numbers.** "
                     f"{len(s['policies'])} policies x {len(s['tasks'])} tasks = {pairs} pairs; per pair "
                     f"{s['num_envs']} envs x {s['episodes_per_env']} episode(s) = {per_pair} episodes "
                     f"({s['episodes']} requested; the protocol uses {PROTOCOL_EPISODES} over all 10 terrain "
                     f"levels).")  # fmt: skip
    else:
        lines.append(f"Protocol evaluation: {len(s['policies'])} policies x {len(s['tasks'])} tasks = {pairs} "
                     f"pairs; per pair {s['num_envs']} envs x {s['episodes_per_env']} episode(s) = {per_pair} "
                     f"episodes.")  # fmt: skip
    ep = s["episode_length_s"]
    if ep is not None and ep != PROTOCOL_EPISODE_S:
        lines.append(f"\n**Episodes shortened to {_fmt_s(ep)} (protocol: {_fmt_s(PROTOCOL_EPISODE_S)}); "
                     f"SR, FR and alive time are not comparable with protocol numbers.**")  # fmt: skip
    else:
        lines.append(f"\nEpisodes of {_fmt_s(PROTOCOL_EPISODE_S)} (protocol).")
    if s["terrain"]:
        t = s["terrain"]
        lines.append(f"\nHeightfield tasks on a reduced terrain: {t['num_cols']} of 20 tile columns, border "
                     f"{t['border']:g} m (same 10 rows and difficulties as the protocol's grid).")  # fmt: skip
    else:
        lines.append("\nFull terrain grid (10 rows x 20 columns).")
    if s["levels"] is not None:
        lines.append(f"\nTerrain levels played (heightfield tasks; one per env): {', '.join(map(str, s['levels']))}.")
    else:
        lines.append("\nTerrain levels: the envs spread over all 10 rows (protocol).")
    lines.append(f"\nDevice {s['device']}, evaluation seed {s['seed']}, deterministic policies, no observation "
                 f"noise. Policies: "
                 + ", ".join(f"{p['name']} (task {p['task']}, seed {p['seed']}, {p.get('iterations') or '?'} it)"
                             for p in s["policies"])
                 + ". Settings and timings: `../demo.json`.\n")  # fmt: skip
    return "\n".join(lines) + "\n"


def rollout_section(info: dict) -> str:
    lines = ["## Rollout\n",
             f"{info['policy']} (seed {info['seed']}) on {info['task']}: {info['steps']} policy steps "
             f"({info['steps'] * info['dt']:g} s), env 0, evaluation seed {info['eval_seed']}"
             + (f", reduced terrain ({info['terrain']['num_cols']} columns)" if info.get("terrain") else "")
             + f"; {info['episode_ends']} episode end(s). Still: frame {info['still_frame']} of the GIF.\n",
             "![Rollout still](figures/rollout.png)\n",
             "![Rollout (animated)](figures/rollout.gif)\n"]  # fmt: skip
    return "\n".join(lines)


def _insert_after_title(text: str, block: str) -> str:
    head, sep, rest = text.partition("\n")
    if not head.startswith("# "):
        return block + "\n" + text
    return head + sep + "\n" + block + rest


def run_demo(policies_dir=None, out_dir="demo_report", tasks: Sequence[str] = DEMO_TASKS, episodes: int = 8,
             num_envs: int | None = None, device: str = "cpu", seed: int = 0, episode_length_s: float | None = None,
             progress: Callable[[int, int, str], None] | None = None, *, small_terrain: bool | None = None,
             levels: Sequence[int] | None | str = "spread", rollout_steps: int = ROLLOUT_STEPS,
             all_seeds: bool = False) -> Path:  # fmt: skip
    """Evaluate the shipped policies on ``tasks`` and write the report folder ``out_dir``.

    Args:
        policies_dir: folder with manifest.json (default: the package's ``pretrained/``).
        out_dir: output folder (absent, empty or an earlier demo's; replaced when complete).
        tasks: tasks to evaluate every policy on.
        episodes: least episodes per (policy, task); K = ceil(episodes / num_envs) per env.
        num_envs: parallel envs per evaluation (None: min(episodes, 1024)).
        device: ``cpu`` or ``cuda:N``.
        seed: evaluation seed (terrain, spawns, commands).
        episode_length_s: shorter episodes for CPU speed (None: the protocol's 20 s); the report
            says so in bold.
        progress: called as ``progress(done, total, stage)``: episodes done over every pair, and a
            description of the current stage.
        small_terrain: the 2-column terrain (``CPU_TERRAIN``) for heightfield tasks; None = on a CPU.
        levels: terrain levels to play; ``"spread"`` = ``spread_levels(num_envs)``, None = the
            protocol's (every row).
        rollout_steps: policy steps of the rollout picture.
        all_seeds: every shipped training seed of each policy name (default: its lowest only, so the
            demo stays small as seeds are shipped).

    Returns the path of ``out_dir/report/report.md``. Raises ValueError (one line) for bad input
    (``NoPoliciesError`` when there is no manifest), RuntimeError when an evaluation gets stuck.
    """
    from newton_go2 import tasks as T
    from newton_go2.evaluate.evaluator import env_task_cfg, evaluate, write_results
    from newton_go2.evaluate.metrics import TASKS
    from newton_go2.evaluate.play import rollout, write_preview_gif
    from newton_go2.evaluate.report import build_report

    t_start = time.perf_counter()
    folder = Path(PRETRAINED_DIR if policies_dir is None else policies_dir)
    tasks = list(dict.fromkeys(tasks))
    bad = [t for t in tasks if t not in TASKS]
    if not tasks or bad:
        raise ValueError(f"unknown evaluation task {bad[0]!r}; allowed: {', '.join(TASKS)}" if bad
                         else "need at least one task")  # fmt: skip
    episodes = int(episodes)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    n = min(episodes, PROTOCOL_EPISODES) if num_envs is None else int(num_envs)
    if n < 1:
        raise ValueError(f"num_envs must be >= 1, got {n}")
    k = math.ceil(episodes / n)
    if episode_length_s is not None and not (math.isfinite(episode_length_s) and episode_length_s >= 0.02):
        raise ValueError(f"episode_length_s={episode_length_s!r}: must be >= 0.02 (one policy step)")
    small_terrain = device == "cpu" if small_terrain is None else bool(small_terrain)
    terrain = dict(CPU_TERRAIN) if small_terrain else None
    level_list = spread_levels(n) if levels == "spread" else (None if levels is None else [int(v) for v in levels])
    overrides = {"episode_length_s": float(episode_length_s)} if episode_length_s is not None else None

    small = _is_small(episodes, episode_length_s, terrain, level_list)
    policies = []
    entries = read_manifest(policies_dir)
    if not all_seeds:
        lowest = {}
        for e in entries:
            lowest[e["name"]] = min(lowest.get(e["name"], e["seed"]), e["seed"])
        entries = [e for e in entries if e["seed"] == lowest[e["name"]]]
    for entry in entries:  # load and check everything before the first (long) evaluation
        policy = load_shipped_policy(entry, folder, device)
        for task in tasks:
            try:
                env_task_cfg(policy.obs_dim, task, overrides)
            except ValueError as exc:
                raise ValueError(f"policy {entry['name']}: {exc}") from None
        policies.append((entry, policy))
    out_dir = Path(out_dir)
    stage = _prepare_out(out_dir)
    try:
        total = len(policies) * len(tasks) * n * k
        base = 0
        results, timings = [], {"evaluate_s": {}}

        def env_kwargs_of(task: str) -> dict:
            plane = T.load_task(task).terrain_types == ("plane",)
            return {} if plane or terrain is None else {"terrain": dict(terrain)}

        for entry, policy in policies:
            for task in tasks:
                label = f"{entry['name']}_s{entry['seed']} on {task}"
                if progress is not None:
                    progress(base, total, label)

                def step(done, _total, base=base, label=label):
                    if progress is not None:
                        progress(base + done, total, label)

                t0 = time.perf_counter()
                result = evaluate(policy, task, episodes=episodes, num_envs=n, device=device, seed=seed,
                                  levels=level_list, env_kwargs=env_kwargs_of(task), task_cfg_overrides=overrides,
                                  policy_name=entry["name"], checkpoint=str(folder / entry["file"]),
                                  progress=step)  # fmt: skip
                result["demo"] = {"small": small, "manifest_entry": entry}
                timings["evaluate_s"][label] = round(time.perf_counter() - t0, 3)
                results.append(result)
                base += n * k
        write_results(results, stage / "results")

        # the rollout picture: the first policy whose task is evaluated here, on its own task
        entry, policy = next(((e, p) for e, p in policies if e["task"] in tasks), policies[0])
        r_task = entry["task"]
        r_terrain = None
        if terrain is not None and T.load_task(r_task).terrain_types != ("plane",):
            r_terrain = {**terrain, "num_cols": max(terrain["num_cols"], len(T.load_task(r_task).terrain_types))}
        if progress is not None:
            progress(total, total, f"rollout {entry['name']} on {r_task}")
        t0 = time.perf_counter()
        roll = rollout(policy, r_task, steps=rollout_steps, device=device, seed=seed,
                       env_kwargs={"terrain": r_terrain} if r_terrain else None)  # fmt: skip
        timings["rollout_s"] = round(time.perf_counter() - t0, 3)
        fig_dir = stage / "report" / "figures"
        t0 = time.perf_counter()
        gif = write_preview_gif(roll["body_q"], fig_dir / "rollout.gif", fps=25, stride=2, dt=roll["dt"],
                                title=f"{entry['name']} on {r_task}", terrain=roll["terrain"],
                                commands=roll["commands"])  # fmt: skip
        n_frames = len(range(0, roll["body_q"].shape[0], 2))
        write_still(gif, fig_dir / "rollout.png")
        timings["gif_s"] = round(time.perf_counter() - t0, 3)

        if progress is not None:
            progress(total, total, "report")
        t0 = time.perf_counter()
        report = build_report(stage / "results", stage / "report")
        settings = {
            "policies_dir": str(folder), "tasks": tasks, "episodes": episodes, "num_envs": n,
            "episodes_per_env": k, "episodes_per_pair": n * k, "device": device, "seed": seed,
            "episode_length_s": episode_length_s, "terrain": terrain, "levels": level_list,
            "small": small, "all_seeds": bool(all_seeds),
            "policies": [e for e, _ in policies],
        }  # fmt: skip
        roll_info = {"policy": entry["name"], "seed": entry["seed"], "task": r_task, "steps": rollout_steps,
                     "dt": roll["dt"], "eval_seed": seed, "terrain": r_terrain,
                     "episode_ends": int(roll["dones"].sum()), "still_frame": n_frames // 2,
                     "gif": "report/figures/rollout.gif", "png": "report/figures/rollout.png"}  # fmt: skip
        text = _insert_after_title(report.read_text(), demo_note(settings))
        atomic_write_text(report, text.rstrip("\n") + "\n\n" + rollout_section(roll_info))
        timings["report_s"] = round(time.perf_counter() - t0, 3)
        timings["total_s"] = round(time.perf_counter() - t_start, 3)
        atomic_write_json(stage / "demo.json", {
            "settings": settings, "manifest": {"policies": [e for e, _ in policies]}, "rollout": roll_info,
            "timings": timings, "report": "report/report.md", "results": "results",
            "host": {"python": platform.python_version(), "torch": torch.__version__, "platform": platform.platform()},
        })  # fmt: skip
        _swap_in(stage, out_dir)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return out_dir / "report" / "report.md"


def _is_small(episodes, episode_length_s, terrain, levels) -> bool:
    """Anything short of the protocol (1024 episodes, 20 s, full terrain, every level)."""
    shortened = episode_length_s is not None and episode_length_s != PROTOCOL_EPISODE_S
    return episodes < PROTOCOL_EPISODES or shortened or terrain is not None or levels is not None
