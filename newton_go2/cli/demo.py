"""``newton-go2 demo``: the shipped pretrained policies -> a small cross-evaluation -> a report folder."""

from __future__ import annotations

import json
from pathlib import Path

import click
from click.core import ParameterSource

from newton_go2.cli.common import DEVICE, OutputPath
from newton_go2.cli.eval import BENCHMARK_TASKS, TaskListType

CPU_EPISODE_S = 3.0
"""Episode length [s] of the default run on a CPU (the protocol's is 20 s)."""


class InputError(click.ClickException):
    """A one-line ``Error: ...`` with exit code 2 (bad input), without the usage text."""

    exit_code = 2


def _explicit(ctx: click.Context, name: str) -> bool:
    return ctx.get_parameter_source(name) not in (ParameterSource.DEFAULT, None)


@click.command("demo")
@click.option("--policies", "policies_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Folder with manifest.json and the policies it names (default: the shipped ones).")
@click.option("--out", "out_dir", type=OutputPath(dir_okay=True, file_okay=False, path_type=Path),
              default="demo_report", show_default=True,
              help="Report folder (replaced when complete; must be new, empty or an earlier demo's).")
@click.option("--tasks", type=TaskListType(), default=",".join(BENCHMARK_TASKS), show_default=True,
              help="Comma-separated tasks to evaluate every policy on.")
@click.option("--episodes", type=click.IntRange(min=1), default=8, show_default=True,
              help="Least episodes per (policy, task).")
@click.option("--num-envs", type=click.IntRange(min=1), default=None,
              help="Parallel envs per evaluation (default min(episodes, 1024): one episode each).")
@click.option("--device", type=DEVICE, default="cpu", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Evaluation seed (terrain, spawns, commands).")
@click.option("--episode-length-s", type=click.FloatRange(min=0.02), default=None,
              help=f"Episode length (default: {CPU_EPISODE_S:g} s on a CPU, the protocol's 20 s on a GPU).")
@click.option("--full", is_flag=True,
              help="The protocol's evaluation: 1024 episodes (1024 envs), 20 s episodes, full terrain, every level.")
@click.option("--all-seeds", is_flag=True,
              help="Every shipped training seed of each policy (default: its lowest seed only).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Print demo.json (settings, timings, report path) on stdout.")
@click.pass_context
def demo(ctx, policies_dir, out_dir, tasks, episodes, num_envs, device, seed, episode_length_s, full, all_seeds, quiet,
         as_json):  # fmt: skip
    """Evaluate the shipped pretrained policies on every task and write a report folder: the
    success-rate matrix heatmap, the outcome bars, tables and a rollout picture (GIF + PNG).

    The default run is small: 8 episodes per (policy, task) of 3 s each, one per env, on a
    reduced terrain (2 of 20 tile columns) with the envs on levels spread from easy to hard;
    the report states these counts and that they are not protocol numbers. Each policy plays
    with its lowest shipped training seed (--all-seeds: every one). With the 8 shipped policies
    (five specialists, three multi-task) and 5 tasks it takes about two minutes on a laptop CPU
    (95 s on a 2-core VM with a warm kernel cache; plus a few minutes of one-off Warp kernel
    compilation on the very first run). On a GPU, episodes are the protocol's 20 s on the full
    terrain; --full (or --episodes 1024) makes it the full evaluation.

    \b
    Examples:
      newton-go2 demo
      newton-go2 demo --tasks A1,A2 --episodes 4 --out demo_quick
      newton-go2 demo --device cuda:0 --full --out demo_full
      newton-go2 demo --policies my_policies/ --tasks A1,B1 --device cuda:0 --episodes 256
    """
    from tqdm import tqdm

    from newton_go2.evaluate import demo as D

    gpu = device != "cpu"
    if full:
        if _explicit(ctx, "episode_length_s") and episode_length_s != D.PROTOCOL_EPISODE_S:
            raise InputError("--full plays the protocol's 20 s episodes; drop --episode-length-s")
        if _explicit(ctx, "episodes") and episodes < D.PROTOCOL_EPISODES:
            raise InputError(f"--full is at least {D.PROTOCOL_EPISODES} episodes per pair; drop --episodes "
                             f"or give >= {D.PROTOCOL_EPISODES}")  # fmt: skip
        episodes = max(episodes, D.PROTOCOL_EPISODES) if _explicit(ctx, "episodes") else D.PROTOCOL_EPISODES
        episode_length_s = None
        small_terrain, levels = False, None
        if not gpu:
            click.echo("note: --full on a CPU takes hours; use --device cuda:0", err=True)
    else:
        if episode_length_s is None and not gpu:
            episode_length_s = CPU_EPISODE_S
        small_terrain, levels = None, "spread"

    bar = None

    def progress(done, total, stage):
        nonlocal bar
        if bar is None:  # opened at the first report, after the manifest and the policies are checked
            bar = tqdm(total=total, unit="ep", dynamic_ncols=True)
        bar.total = total
        bar.set_description_str(stage, refresh=False)
        bar.update(done - bar.n)

    try:
        report = D.run_demo(policies_dir, out_dir, tasks=tasks, episodes=episodes, num_envs=num_envs, device=device,
                            seed=seed, episode_length_s=episode_length_s, progress=None if (quiet or as_json) else progress,
                            small_terrain=small_terrain, levels=levels, all_seeds=all_seeds)  # fmt: skip
    except ValueError as exc:
        raise InputError(str(exc)) from None
    except RuntimeError as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        if bar is not None:
            bar.close()
    info = json.loads((out_dir / "demo.json").read_text())
    if as_json:
        click.echo(json.dumps({**info, "report": str(report)}, indent=2))
        return
    s = info["settings"]
    summary = json.loads((out_dir / "results" / "summary.json").read_text())
    for e in summary:
        m = e["summary"]
        click.echo(f"{e['policy']}_s{e['seed']} on {e['task']}: SR {m['SR']:.3f}  FR {m['FR']:.3f}  "
                   f"({m['n_episodes']} episodes)")  # fmt: skip
    kind = "small demo evaluation" if s["small"] else "protocol evaluation"
    length = s["episode_length_s"] if s["episode_length_s"] is not None else D.PROTOCOL_EPISODE_S
    click.echo(f"{kind}: {s['episodes_per_pair']} episodes of {length:g} s per pair, "
               f"{info['timings']['total_s']:.0f} s")  # fmt: skip
    click.echo(f"report: {report}")
