"""Loading a trained actor for inference (evaluation, play, export) from a checkpoint's weights."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from newton_go2.train.config import ppo_cfg
from newton_go2.train.run import actor_state, load_checkpoint


@dataclass
class Policy:
    """A deterministic actor (the action mean) and what it was trained on."""

    actor: torch.nn.Module
    task: str
    obs_dim: int
    conditioned: bool
    iteration: int
    seed: int
    history_len: int = 0  # steps in the "history" observation group the actor reads (0 = none)

    @torch.inference_mode()
    def __call__(self, obs: TensorDict) -> torch.Tensor:
        return self.actor(obs)


def load_policy(path, device: str = "cpu") -> Policy:
    """Rebuild the rsl-rl MLP actor of a checkpoint (``model_<it>.pt`` or a run folder) on ``device``;
    every load problem is a one-line ValueError (a user's file, not a bug)."""
    try:
        return _load_policy(path, device)
    except ValueError:
        raise
    except (RuntimeError, KeyError, OSError, EOFError, TypeError) as exc:  # load_state_dict, odd contents
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"checkpoint {path} cannot be loaded as a newton-go2 actor: {first}") from exc


def _load_policy(path, device: str) -> Policy:
    from rsl_rl.utils import resolve_callable

    from newton_go2.kernels.terms import history_columns
    from newton_go2.tasks import load_task

    ckpt = load_checkpoint(path, map_location=device)
    infos = ckpt.get("infos") or {}
    missing = {"task", "obs_dim"} - set(infos)
    if missing:
        raise ValueError(f"checkpoint {path} lacks {sorted(missing)} in its infos (not written by newton-go2 train)")
    actor_cfg = dict(ppo_cfg(load_task(infos["task"]))["actor"])
    model_class = resolve_callable(actor_cfg.pop("class_name"))
    history_len = int(infos.get("history_len", 0))
    groups = {"policy": torch.zeros(1, infos["obs_dim"])}
    if history_len:
        groups["history"] = torch.zeros(1, history_len * len(history_columns()))
    dummy = TensorDict(groups, batch_size=[1])
    actor = model_class(dummy, {"actor": ["policy"]}, "actor", 12, **actor_cfg)
    actor.load_state_dict(actor_state(ckpt))
    actor.to(device).eval()
    return Policy(actor, infos["task"], int(infos["obs_dim"]), bool(infos.get("conditioned", False)),
                  int(ckpt.get("iter", -1)), int(infos.get("seed", 0)), history_len)  # fmt: skip
