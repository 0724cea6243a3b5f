"""``newton-go2 bench ...``: throughput benchmarks with JSON output."""

from __future__ import annotations

import json
import shlex
import sys

import click

from newton_go2.cli.common import DEVICE, IntListType, OutputPath
from newton_go2.train.config import TORCH_COMPILE_MODES


def _emit(benchmark: str, device: str, rows: list, json_path: str | None):
    """The benchmark's JSON (with the command, device, GPU, date and versions): to a file or stdout."""
    from newton_go2.evaluate.throughput import machine_info
    from newton_go2.util import atomic_write_json

    out = {"benchmark": benchmark, "command": "newton-go2 " + shlex.join(sys.argv[1:]), **machine_info(device),
           "results": rows}  # fmt: skip
    if json_path:
        atomic_write_json(json_path, out)
        click.echo(f"wrote {json_path}")
    else:
        click.echo(json.dumps(out, indent=2))


@click.group()
def bench():
    """Benchmarks (JSON output; record them under benchmarks/ with device, date and command).

    \b
    Example:
      newton-go2 bench env --num-envs 1024,4096,16384 --device cuda:0 --json benchmarks/env_plane.json
    """


@bench.command("env")
@click.option("--num-envs", type=IntListType(1), default="4", show_default=True,
              help="Comma-separated world counts; several give a scaling curve.")  # fmt: skip
@click.option("--device", type=DEVICE, default="cpu", show_default=True, help="cpu, cuda or cuda:N.")
@click.option("--terrain", type=click.Choice(["plane", "mixed"]), default="plane", show_default=True,
              help="plane, or the four-type mixed terrain (flat/rough/stairs/gap) with the height scan.")  # fmt: skip
@click.option("--full-step", is_flag=True,
              help="Time the whole env step (multi-task env on the mixed terrain) beside physics alone.")  # fmt: skip
@click.option("--contacts", type=click.Choice(["default", "mujoco"]), default="default", show_default=True,
              help="default: Newton's collision pipeline on heightfields, MuJoCo's on the plane; mujoco: "
                   "MuJoCo-Warp's heightfield prisms everywhere (diverges under random actions; for comparison).")  # fmt: skip
@click.option("--steps", type=click.IntRange(min=1), default=200, show_default=True, help="Timed policy steps.")
@click.option("--warmup", type=click.IntRange(min=1), default=20, show_default=True, help="Untimed steps first.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "json_path", type=OutputPath(dir_okay=False), default=None,
              help="Also write the results to this JSON file.")  # fmt: skip
def bench_env_cmd(num_envs, device, terrain, full_step, contacts, steps, warmup, seed, json_path):
    """Time the env's policy step (physics, kernels, reset) for each world count.

    \b
    Examples:
      newton-go2 bench env --num-envs 4 --device cpu --steps 50
      newton-go2 bench env --num-envs 1024,4096,16384 --device cuda:0 --json benchmarks/env_plane_h100.json
      newton-go2 bench env --num-envs 4096 --terrain mixed --device cuda:0
      newton-go2 bench env --num-envs 4096 --full-step --device cuda:0
    """
    from newton_go2.evaluate.throughput import bench_env, bench_full_step

    rows = []
    for n in num_envs:
        if full_step:
            row = bench_full_step(n, device, steps=steps, warmup=warmup, seed=seed, contacts=contacts)
            rows.append(row)
            ms = row["ms_per_policy_step"]
            click.echo(f"num_envs={n:6d}  full env steps/s={row['env_steps_per_s']:>11,.0f}  "
                       f"physics alone={row['physics_only_env_steps_per_s']:>11,.0f}  "
                       f"ratio={row['full_over_physics']:.3f}  ms full={ms['full']:.3f} physics={ms['physics']:.3f} "
                       f"env_kernels={ms['env_kernels']:.3f} "
                       f"scan={ms['height_scan']:.3f}  graph={row['cuda_graph']} finite={row['finite']}")  # fmt: skip
            continue
        row = bench_env(n, device, terrain=terrain, steps=steps, warmup=warmup, seed=seed, contacts=contacts)
        rows.append(row)
        ms = row["ms_per_policy_step"]
        click.echo(
            f"num_envs={n:6d}  env steps/s={row['env_steps_per_s']:>11,.0f}  "
            f"physics steps/s={row['physics_steps_per_s']:>12,.0f}  "
            f"ms/step physics={ms['physics']:.3f} kernels={ms['kernels']:.3f} reset={ms['reset']:.3f}  "
            f"graph={row['cuda_graph']} overflow={row['overflow_worlds']} finite={row['finite']}"
        )
    _emit("env", device, rows, json_path)


@bench.command("train")
@click.option("--num-envs", type=IntListType(1), default="8", show_default=True, help="Comma-separated world counts.")
@click.option("--task", default="MTL", show_default=True, help="Task to train (see `newton-go2 tasks`).")
@click.option("--device", type=DEVICE, default="cpu", show_default=True)
@click.option("--iterations", type=click.IntRange(min=1), default=10, show_default=True, help="Timed PPO iterations.")
@click.option("--warmup", type=click.IntRange(min=0), default=2, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--torch-compile", "torch_compile", type=click.Choice(TORCH_COMPILE_MODES), default=None,
              help="torch.compile the actor and critic (off by default).")
@click.option("--surgery", type=click.Choice(["none", "pcgrad", "cagrad"]), default="none", show_default=True,
              help="Gradient surgery between tasks in the update (as train --pcgrad / --cagrad).")
@click.option("--json", "json_path", type=OutputPath(dir_okay=False), default=None)
def bench_train_cmd(num_envs, task, device, iterations, warmup, seed, torch_compile, surgery, json_path):
    """Time PPO training (collection + update) in env steps per second.

    \b
    Examples:
      newton-go2 bench train --num-envs 4096 --task MTL --device cuda:0 --json benchmarks/train_mtl.json
      newton-go2 bench train --num-envs 8 --task A1 --iterations 2 --device cpu
      newton-go2 bench train --num-envs 1024 --task B1 --device cuda:0 --torch-compile default
      newton-go2 bench train --num-envs 4096 --task MTL --device cuda:0 --surgery pcgrad
    """
    from newton_go2.evaluate.throughput import bench_train
    from newton_go2.tasks import TASKS

    if task not in TASKS:
        raise click.BadParameter(f"unknown task {task!r}; allowed: {', '.join(TASKS)}", param_hint="--task")
    rows = []
    for n in num_envs:
        row = bench_train(n, device, task=task, iterations=iterations, warmup=warmup, seed=seed,
                          torch_compile=torch_compile, surgery=surgery)
        rows.append(row)
        click.echo(f"num_envs={n:6d}  train env steps/s={row['env_steps_per_s']:>11,.0f}  "
                   f"collection={row['collection_env_steps_per_s']:>11,.0f}  "
                   f"s/it collect={row['s_per_iteration']['collect']:.3f} update={row['s_per_iteration']['update']:.3f}")  # fmt: skip
    _emit("train", device, rows, json_path)


@bench.command("dist")
@click.option("--gpus", type=IntListType(1), default="1,2", show_default=True,
              help="Comma-separated rank counts (one process a GPU; 1 is the baseline of the efficiency).")
@click.option("--task", default="B1", show_default=True, help="Task to train (see `newton-go2 tasks`).")
@click.option("--num-envs", type=click.IntRange(min=1), default=1024, show_default=True, help="Worlds a rank.")
@click.option("--device", type=DEVICE, default="cuda", show_default=True, help="cuda (NCCL) or cpu (gloo).")
@click.option("--iterations", type=click.IntRange(min=1), default=30, show_default=True, help="Timed PPO iterations.")
@click.option("--warmup", type=click.IntRange(min=0), default=5, show_default=True)
@click.option("--json", "json_path", type=OutputPath(dir_okay=False), default=None)
def bench_dist_cmd(gpus, task, num_envs, device, iterations, warmup, json_path):
    """Distributed training throughput (torchrun, `train --distributed`) at several rank counts, and
    the scaling efficiency against one rank of the same code (weak scaling: --num-envs a rank).

    \b
    Examples:
      newton-go2 bench dist --gpus 1,2,4 --task B1 --device cuda --json benchmarks/train_dist_h100.json
      newton-go2 bench dist --gpus 1,2 --task A1 --num-envs 4 --iterations 1 --warmup 1 --device cpu
    """
    import tempfile

    from newton_go2.evaluate.throughput import bench_distributed
    from newton_go2.tasks import TASKS

    if task not in TASKS:
        raise click.BadParameter(f"unknown task {task!r}; allowed: {', '.join(TASKS)}", param_hint="--task")
    if device.startswith("cuda"):
        import torch

        have = torch.cuda.device_count()
        if max(gpus) > have:
            raise click.BadParameter(f"{max(gpus)} ranks need {max(gpus)} GPUs; this machine has {have}",
                                     param_hint="--gpus")  # fmt: skip
        device = "cuda"  # every rank takes cuda:<local rank>
    with tempfile.TemporaryDirectory(prefix="bench_dist_") as work:
        rows = bench_distributed(list(gpus), device, work, task=task, num_envs=num_envs, iterations=iterations,
                                 warmup=warmup, echo=click.echo)  # fmt: skip
    _emit("dist", device, rows, json_path)
