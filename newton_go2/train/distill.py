"""Distilling the specialists into one multi-task policy (beyond the seed).

The multi-task env gives every env a task (A2 on flat, B1 on rough, B2 on stairs, C2 on gaps). The
teacher, ``SpecialistTeacher``, answers each env with the action of that task's specialist; the
student, the multi-task actor, learns to match it on the states it visits itself (DAgger, through
rsl-rl's ``Distillation``: the student acts, the teacher labels). Specialists read the 235
observations; they get the noise-free critic group without its one-hot.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from newton_go2 import tasks as T
from newton_go2.kernels.terms import obs_dim

STUDENT_INIT_STD = 0.1  # exploration of the student's own rollouts; the loss reads only its mean


def teacher_tasks(task: T.TaskCfg) -> list[str]:
    """The specialist each terrain of a multi-task env calls for, in the env's task-slot order."""
    if not task.multi_task:
        raise ValueError(f"distillation trains a multi-task policy; {task.name} is a specialist")
    return sorted({T.task_for_env_terrain(task, ty).name for ty in task.terrain_types})


def parse_teachers(text: str, task: T.TaskCfg) -> dict[str, str]:
    """``A2=PATH,B1=PATH,...`` -> {task: checkpoint}; every task of the env exactly once."""
    want = teacher_tasks(task)
    teachers: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, path = item.partition("=")
        if not sep or not path:
            raise ValueError(f"{item!r} is not TASK=CHECKPOINT (tasks: {', '.join(want)})")
        if name not in want:
            raise ValueError(f"no specialist {name!r} in {task.name}; its tasks: {', '.join(want)}")
        if name in teachers:
            raise ValueError(f"specialist {name} given twice")
        if not Path(path).exists():
            raise ValueError(f"{name}={path}: no such checkpoint or run folder")
        load_teacher(name, path)  # every check now, not after the env is built
        teachers[name] = path
    missing = [n for n in want if n not in teachers]
    if missing:
        raise ValueError(f"no checkpoint for {', '.join(missing)}; give all of {', '.join(want)}")
    return teachers


def load_teacher(name: str, path):
    """The specialist policy at ``path`` (a run folder or ``.pt``) as the teacher for task ``name``:
    ValueError unless it loads and is a ``name`` specialist reading the 235 observations."""
    from newton_go2.train.policy import load_policy

    policy = load_policy(path)
    if policy.obs_dim != obs_dim(False) or policy.history_len:
        raise ValueError(f"teacher {name} ({path}) reads {policy.obs_dim} observations; "
                         f"a specialist reads {obs_dim(False)}")  # fmt: skip
    if policy.task != name:
        raise ValueError(f"teacher for {name} ({path}) is a {policy.task} policy")
    return policy


class SpecialistTeacher(torch.nn.Module):
    """Each env's action from its own task's specialist (deterministic means, frozen).

    Built by rsl-rl's ``Distillation`` as a model class: ``checkpoints`` maps task names to
    specialist checkpoints (run folders or ``.pt``, weights-only ones too), ``task_names`` is the
    env's task-slot order. Reads the ``critic`` group's first 235 columns and the ``task`` group."""

    is_recurrent = False

    def __init__(self, obs: TensorDict, obs_groups: dict, obs_set: str, output_dim: int, *,
                 checkpoints: dict[str, str], task_names: list[str]) -> None:  # fmt: skip
        super().__init__()
        missing = [n for n in task_names if n not in checkpoints]
        if missing:
            raise ValueError(f"no specialist checkpoint for {', '.join(missing)}")
        self.members = torch.nn.ModuleList(load_teacher(name, checkpoints[name]).actor for name in task_names)
        self.task_names = list(task_names)
        self.requires_grad_(False)

    def forward(self, obs: TensorDict, masks=None, hidden_state=None, stochastic_output: bool = False) -> torch.Tensor:
        x = obs["critic"][:, : obs_dim(False)]
        slot = obs["task"][:, 0].long()
        inputs = TensorDict({"policy": x}, batch_size=[x.shape[0]])
        actions = torch.stack([m(inputs) for m in self.members])  # (K, N, 12): every member on every env
        return actions.gather(0, slot.view(1, -1, 1).expand(1, -1, actions.shape[-1])).squeeze(0)

    # the recurrent-model interface rsl-rl calls on every model (an MLP holds no state)
    def reset(self, dones=None, hidden_state=None) -> None:
        pass

    def get_hidden_state(self):
        return None

    def detach_hidden_state(self, dones=None) -> None:
        pass


def distill_cfg(task: T.TaskCfg, teachers: dict[str, str], ppo: dict) -> dict:
    """rsl-rl ``Distillation`` settings: the student is the task's actor (as PPO would build it, so
    evaluation loads it the same way), 2 epochs over the 24 steps with a gradient step every 6
    (8 per iteration), lr 1e-3, MSE on the action means, grad-norm clip 1.0."""
    if task.actor != "mlp":
        raise ValueError(f"distillation needs an MLP student; {task.name} has actor {task.actor!r}")
    student = dict(ppo["actor"])
    student["distribution_cfg"] = {**student["distribution_cfg"], "init_std": STUDENT_INIT_STD}
    return {
        "num_steps_per_env": ppo["num_steps_per_env"],
        "check_for_nan": False,
        "obs_groups": {"student": ["policy"], "teacher": ["critic"]},
        "algorithm": {"class_name": "Distillation", "num_learning_epochs": 2, "gradient_length": 6,
                      "learning_rate": 1e-3, "max_grad_norm": 1.0, "loss_type": "mse"},  # fmt: skip
        "student": student,
        "teacher": {"class_name": "newton_go2.train.distill:SpecialistTeacher",
                    "checkpoints": dict(teachers), "task_names": teacher_tasks(task)},  # fmt: skip
        "multi_gpu": None,
    }
