"""``newton-go2 eval``: checkpoints x tasks -> <out>/<policy>_s<seed>/<task>.json and <out>/summary.json."""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone
from pathlib import Path

import click

from newton_go2.cli.common import DEVICE, IntListType, OutputPath, output_options
from newton_go2.tasks import HELD_OUT_BASE, SPECIALISTS
from newton_go2.util import append_jsonl, gpu_name

BENCHMARK_TASKS = SPECIALISTS  # the default: the benchmark's five
EVAL_TASKS = BENCHMARK_TASKS + tuple(HELD_OUT_BASE)  # and the held-out terrains


class TaskListType(click.ParamType):
    """A comma-separated list of evaluation tasks (A1..C2, held-out C1, H1..H3), duplicates dropped."""

    name = "tasks"

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            return list(value)
        names = [v.strip() for v in str(value).split(",") if v.strip()]
        if not names:
            self.fail("need at least one task, e.g. A1,B1", param, ctx)
        for name in names:
            if name not in EVAL_TASKS:
                self.fail(f"unknown task {name!r}; allowed: {', '.join(EVAL_TASKS)}", param, ctx)
        return list(dict.fromkeys(names))


@click.command("eval")
@click.option("--checkpoint", "checkpoints", multiple=True, required=True,
              type=click.Path(exists=True, path_type=Path),
              help="model_<it>.pt, or a run folder (its latest checkpoint); repeat for several.")
@click.option("--task", "tasks", type=TaskListType(), default=",".join(BENCHMARK_TASKS), show_default=True,
              help="Comma-separated tasks to evaluate every checkpoint on; held out (no policy trains on them): "
                   "C1 stepping stones, H1 pyramid slope, H2 boxes, H3 waves.")
@click.option("--episodes", type=click.IntRange(min=1), default=1024, show_default=True,
              help="Least number of completed episodes per (checkpoint, task); each env plays the same number.")
@click.option("--num-envs", type=click.IntRange(min=1), default=None,
              help="Parallel envs (default min(episodes, 1024)).")
@click.option("--device", type=DEVICE, default="cpu", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True,
              help="Evaluation seed (terrain, spawns, commands, noise); same seed -> identical JSON.")
@click.option("--levels", type=IntListType(minimum=0), default=None,
              help="Comma-separated terrain levels (0-9) to spread the envs over (default all 10 rows).")
@click.option("--obs-noise/--no-obs-noise", default=False, show_default=True,
              help="Observation noise as in training (recorded in the JSON).")
@click.option("--policy-name", default=None,
              help="Policy name in the results (default the checkpoint's task, e.g. A1 or MTL); one checkpoint only.")
@click.option("--episode-length-s", type=click.FloatRange(min=0.02), default=None,
              help="Override the 20 s episode length (smoke tests only: not protocol numbers; recorded).")
@click.option("--out", "out_dir", type=OutputPath(file_okay=False, path_type=Path), default="results",
              show_default=True, help="Results folder.")
@click.option("--skip-done", is_flag=True,
              help="Keep each pair whose JSON under --out holds the same checkpoint, iteration and settings "
                   "(evaluation is deterministic: it is what a re-run writes); resumes an interrupted matrix.")
@output_options
def eval_cmd(checkpoints, tasks, episodes, num_envs, device, seed, levels, obs_noise, policy_name,
             episode_length_s, out_dir, skip_done, quiet, as_json):  # fmt: skip
    """Evaluate checkpoints on tasks with the benchmark protocol (SPEC.md "Evaluation protocol").

    Deterministic policy, seeded, curriculum frozen with the envs spread evenly over the terrain
    levels, every env contributing the same number of episodes; a conditioned (multi-task)
    policy gets the evaluated task's terrain id; one that infers its terrain (MTL-infer) has its
    classifier scored too (summary terrain_accuracy). Writes OUT/<policy>_s<seed>/<task>.json
    (summary + episode table) and OUT/summary.json.

    \b
    Examples:
      newton-go2 eval --checkpoint logs/A1/run_s0/model_1499.pt --task A1 --device cuda:0
      newton-go2 eval --checkpoint logs/MTL/run_s0 --episodes 1024 --device cuda:0 --out results/
      newton-go2 eval --checkpoint logs/B1/run_s0 --task B1 --levels 0,5,9 --obs-noise
      newton-go2 eval --checkpoint logs/MTL-infer/run_s0 --task C1,H1,H2,H3 --device cuda:0 --out results/held_out
      newton-go2 eval --checkpoint logs/A1/run_s0 --task A1 --episodes 8 --num-envs 4 --device cpu
      newton-go2 eval --checkpoint logs/A1/run_s0 --checkpoint logs/B1/run_s0 --out results/ --skip-done
    """
    from tqdm import tqdm

    from newton_go2.evaluate import evaluator as E

    if policy_name is not None and len(checkpoints) > 1:
        raise click.UsageError("--policy-name needs a single --checkpoint (each checkpoint is named by its task)")
    if policy_name is not None and not E.NAME_RE.fullmatch(policy_name):
        raise click.BadParameter(f"{policy_name!r} is not usable as a folder name (letters, digits, . _ -)",
                                 param_hint="--policy-name")  # fmt: skip
    try:
        E.levels_per_env(1, levels)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--levels") from None
    overrides = {"episode_length_s": float(episode_length_s)} if episode_length_s is not None else None

    # load and check every checkpoint before the first (long) evaluation
    loaded, names = [], {}
    for path in checkpoints:
        try:
            file = E.resolve_checkpoint(path)
            policy = E.load_eval_policy(file, device)
            for task in tasks:
                E.env_task_cfg(policy.obs_dim, task, overrides)
        except ValueError as exc:
            raise click.BadParameter(f"{path}: {exc}", param_hint="--checkpoint") from None
        name = policy_name or policy.task
        key = f"{name}_s{policy.seed}"
        if key in names:
            raise click.UsageError(f"checkpoints {names[key]} and {file} both map to {out_dir / key}; "
                                   "evaluate them one at a time with --policy-name")  # fmt: skip
        names[key] = file
        loaded.append((file, policy, name))

    written = []
    for file, policy, name in loaded:
        for task in tasks:
            if skip_done:
                request = E.eval_request(policy, task, episodes=episodes, num_envs=num_envs, device=device,
                                         seed=seed, levels=levels, obs_noise=obs_noise, task_cfg_overrides=overrides,
                                         policy_name=name, checkpoint=file)  # fmt: skip
                if (kept := E.stored_result(out_dir, request)) is not None:
                    path = E.result_path(out_dir, kept)
                    written.append({"policy": name, "seed": policy.seed, "task": task, "summary": kept["summary"],
                                    "json": str(path), "kept": True})  # fmt: skip
                    if not (quiet or as_json):
                        click.echo(f"{name}_s{policy.seed} on {task}: kept {path} (same checkpoint and settings)")
                    continue
            bar = tqdm(desc=f"{name}_s{policy.seed} {task}", unit="ep", leave=False, dynamic_ncols=True,
                       disable=quiet or as_json)  # fmt: skip

            def progress(done, total, bar=bar):
                bar.total = total
                bar.update(done - bar.n)

            t0 = time.perf_counter()
            try:
                result = E.evaluate(policy, task, episodes=episodes, num_envs=num_envs, device=device, seed=seed,
                                    levels=levels, obs_noise=obs_noise, task_cfg_overrides=overrides,
                                    policy_name=name, checkpoint=file, progress=progress)  # fmt: skip
            except ValueError as exc:
                raise click.UsageError(str(exc)) from None
            except RuntimeError as exc:
                raise click.ClickException(str(exc)) from None
            finally:
                bar.close()
            wall = time.perf_counter() - t0
            path = E.write_results([result], out_dir)[0]
            # wall-clock stays out of the result JSON, which is byte-identical for the same inputs
            append_jsonl(out_dir / "timings.jsonl", {
                "policy": name, "seed": policy.seed, "task": task, "device": device, "gpu": gpu_name(device),
                "num_envs": result["num_envs"], "episodes": result["summary"]["n_episodes"],
                "env_steps": result["env_steps"], "wall_s": round(wall, 2),
                "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            })  # fmt: skip
            s = result["summary"]
            written.append({"policy": name, "seed": policy.seed, "task": task, "summary": s, "json": str(path)})
            if not (quiet or as_json):
                read = f"  terrain named {s['terrain_accuracy']:.3f}" if "terrain_accuracy" in s else ""
                click.echo(f"{name}_s{policy.seed} on {task}: SR {s['SR']:.3f}  FR {s['FR']:.3f}  "
                           f"lin err {s['mean_lin_err']:.3f} m/s  ang err {s['mean_ang_err']:.3f} rad/s{read}  "
                           f"({s['n_episodes']} episodes, {result['diverged_episodes']} diverged, {wall:.0f} s) -> {path}")  # fmt: skip
    if as_json:
        click.echo(json.dumps({"summary": str(out_dir / "summary.json"), "results": written}, indent=2))
    elif not quiet:
        click.echo(f"summary: {out_dir / 'summary.json'}")
