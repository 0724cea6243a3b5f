"""``newton-go2 train`` and ``newton-go2 tasks``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from newton_go2.cli.common import DEVICE, OutputPath, output_options
from newton_go2.train.config import TORCH_COMPILE_MODES


class TaskType(click.ParamType):
    name = "task"

    def convert(self, value, param, ctx):
        from newton_go2.tasks import TASKS

        if value not in TASKS:
            self.fail(f"unknown task {value!r}; allowed: {', '.join(TASKS)}", param, ctx)
        return value


TASK = TaskType()


@click.command("tasks")
def tasks_cmd():
    """List the registered tasks.

    \b
    Example:
      newton-go2 tasks
    """
    from newton_go2.kernels.terms import obs_dim
    from newton_go2.tasks import DESCRIPTIONS, TASKS

    width = max(map(len, TASKS))
    for name, task in TASKS.items():
        terrain = "/".join(task.terrain_types)
        click.echo(f"{name:{width}s} family {task.family:5s} terrain {terrain:22s} obs {obs_dim(task.conditioned)}  "
                   f"{DESCRIPTIONS.get(name, '')}")  # fmt: skip


@click.command("train")
@click.option("--task", type=TASK, required=True,
              help="A1, A2, B1, B2, C2, MTL, MTL-yaw, MTL-blind, MTL-infer or MTL-infer-yaw (see `newton-go2 tasks`).")
@click.option("--num-envs", type=click.IntRange(min=1), default=None,
              help="Worlds (default 1024; MTL 4096; a resume keeps the run's).")
@click.option("--max-iterations", type=click.IntRange(min=1), default=None,
              help="Total PPO iterations, counting ones done before a resume (default 1500, or the schedule's total).")  # fmt: skip
@click.option("--seed", type=int, default=None, help="Seed (default 0; a resume keeps the run's).")
@click.option("--device", type=DEVICE, default="cpu", show_default=True)
@click.option("--log-root", type=OutputPath(file_okay=False), default="logs", show_default=True)
@click.option("--run-name", default=None, help="Run folder name under logs/<task>/ (default: date_time_s<seed>).")
@click.option("--resume", "resume", type=click.Path(file_okay=False, exists=True), default=None,
              help="A run folder to continue (iteration count and optimiser state carry on).")  # fmt: skip
@click.option("--init-from", type=click.Path(exists=True), default=None,
              help="Start from a checkpoint's weights (e.g. C2 from an A2 run); optimiser and count start fresh.")  # fmt: skip
@click.option("--schedule", "schedule_src", default=None,
              help="Phase schedule: a JSON file, a shipped name (seed_mtl = the seed's P0, P1 step-up, P1 ramp, P2, "
                   "their caps bounding every episode's level; seed_mtl_maxinit = the same phases as the seed's code "
                   "ran them: fresh levels U{0..c} at each phase, then the curriculum climbs freely), "
                   "auto (terrain shares and level caps chosen online from per-task success) or auto-uncapped "
                   "(shares online, no level caps: each env's curriculum alone; for distillation).")
@click.option("--save-interval", type=click.IntRange(min=1), default=50, show_default=True)
@click.option("--time-limit", type=click.FloatRange(min=1), default=None,
              help="Stop (and save) after this many seconds, e.g. to fit a machine's per-call limit; a run "
                   "whose last iterations fit in a tenth of it more finishes instead "
                   "(Ctrl-C and SIGTERM stop and save too).")  # fmt: skip
@click.option("--pcgrad", is_flag=True, help="Resolve gradient conflicts between tasks with PCGrad (multi-task).")
@click.option("--cagrad", is_flag=True, help="Resolve gradient conflicts between tasks with CAGrad instead (multi-task).")
@click.option("--torch-compile", "torch_compile", type=click.Choice(TORCH_COMPILE_MODES), default=None,
              help="torch.compile the actor and critic (off by default).")
@click.option("--distill-from", "distill_src", default=None, metavar="TASK=CKPT,...",
              help="Multi-task only: train the actor by distillation from the specialists instead of PPO, "
                   "e.g. A2=logs/A2/A2_s0,B1=logs/B1/B1_s0,B2=logs/B2/B2_s0,C2=logs/C2/C2_s0.")
@click.option("--note", default=None, help="Free text kept with this chunk in the run's chunks.jsonl "
              "(e.g. 'shared the GPU with 2 other runs').")
@click.option("--distributed", is_flag=True,
              help="One process per GPU under torchrun (gradients all-reduced; rank 0 writes the run folder; "
                   "--time-limit, Ctrl-C or SIGTERM on any rank stops all after the same iteration).")  # fmt: skip
@output_options
def train_cmd(task, num_envs, max_iterations, seed, device, log_root, run_name, resume, init_from, schedule_src,
              save_interval, time_limit, pcgrad, cagrad, torch_compile, distill_src, note, distributed, quiet,
              as_json):  # fmt: skip
    """Train a policy with PPO (rsl-rl), or distil the specialists into a multi-task one; checkpoints and
    logs go to logs/<task>/<run>/.

    \b
    Examples:
      newton-go2 train --task B1 --num-envs 1024 --max-iterations 1500 --device cuda:0
      newton-go2 train --task B1 --resume logs/B1/20261213_010000_s0 --max-iterations 1500 --device cuda:0
      newton-go2 train --task C2 --init-from logs/A2/run_s0/model_1499.pt --device cuda:0
      newton-go2 train --task MTL --schedule seed_mtl --device cuda:0
      newton-go2 train --task MTL --schedule seed_mtl_maxinit --device cuda:0
      newton-go2 train --task MTL --schedule auto --max-iterations 2000 --device cuda:0
      newton-go2 train --task MTL --schedule auto --pcgrad --device cuda:0
      newton-go2 train --task MTL --schedule auto --cagrad --device cuda:0
      newton-go2 train --task MTL --schedule auto --device cuda:0 --distill-from A2=logs/A2/A2_s0,B1=logs/B1/B1_s0,B2=logs/B2/B2_s0,C2=logs/C2/C2_s0
      newton-go2 train --task A1 --num-envs 8 --max-iterations 2 --device cpu
      torchrun --nproc-per-node 2 -m newton_go2 train --task B1 --device cuda --distributed --run-name b1_2gpu
    """
    from newton_go2.tasks import load_task
    from newton_go2.train.run import end_distributed, train
    from newton_go2.train.schedule import load_schedule

    if pcgrad and cagrad:
        raise click.BadParameter("--pcgrad and --cagrad are alternatives; give one", param_hint="--cagrad")
    distill_from = None
    if distill_src is not None:
        from newton_go2.train.distill import parse_teachers

        try:
            distill_from = parse_teachers(distill_src, load_task(task))
        except ValueError as e:
            raise click.BadParameter(str(e), param_hint="--distill-from") from None
    schedule = None
    if schedule_src is not None:
        if not load_task(task).multi_task:
            raise click.BadParameter(f"schedules switch terrain shares of the multi-task env; {task} is a specialist",
                                     param_hint="--schedule")  # fmt: skip
        if schedule_src in ("auto", "auto-uncapped"):
            from newton_go2.train.auto_schedule import AutoSchedule

            schedule = AutoSchedule(adapt_caps=schedule_src == "auto", name=schedule_src)
        else:
            try:
                schedule = load_schedule(schedule_src)
            except ValueError as e:
                raise click.BadParameter(str(e), param_hint="--schedule") from None
    if max_iterations is None:
        max_iterations = getattr(schedule, "total_iterations", 1500)
    try:
        result = train(task, num_envs, max_iterations, seed, device, log_root=log_root, run_name=run_name,
                       resume=resume, init_from=init_from, save_interval=save_interval, time_limit_s=time_limit,
                       schedule=schedule, distributed=distributed, pcgrad=pcgrad, cagrad=cagrad,
                       torch_compile=torch_compile, note=note, distill_from=distill_from,
                       echo=(lambda *a, **k: None) if (quiet or as_json) else click.echo)  # fmt: skip
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    if distributed:
        end_distributed()
        if int(os.environ.get("RANK", "0")) != 0:
            return Path(result.run_dir)
    if as_json:
        click.echo(json.dumps({"run_dir": str(result.run_dir), "last_iteration": result.last_iteration,
                               "checkpoint": str(result.checkpoint), "env_steps": result.env_steps,
                               "wall_s": result.wall_s}, indent=2))  # fmt: skip
        return Path(result.run_dir)
    click.echo(f"run folder: {result.run_dir}  last iteration: {result.last_iteration}  "
               f"checkpoint: {result.checkpoint}  env steps: {result.env_steps:,}  wall: {result.wall_s:.0f} s")  # fmt: skip
    return Path(result.run_dir)
