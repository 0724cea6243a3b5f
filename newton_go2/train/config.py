"""PPO settings (SPEC.md "PPO") as a fresh rsl-rl 5.x config dict per call.

rsl-rl pops ``class_name`` keys out of the dict it is given, so every runner gets its own copy.
"""

from __future__ import annotations

from newton_go2.tasks import TaskCfg

HIDDEN_DIMS = [512, 256, 128]
TORCH_COMPILE_MODES = ("default", "max-autotune-no-cudagraphs")  # rsl-rl refuses the CUDA-graph modes


def ppo_cfg(task: TaskCfg, learning_rate: float | None = None, pcgrad: bool = False, cagrad: bool = False) -> dict:
    """Specialists: lr 1e-3 adaptive, entropy 0.01, scalar std 1.0; multi-task: lr fixed per phase,
    entropy 0.001, log std 0.5. Both: 24 steps per env, 5 epochs x 4 mini-batches, gamma 0.99,
    lambda 0.95, clip 0.2, desired KL 0.01, grad-norm clip 1.0, value coefficient 1.0."""
    specialist = not task.multi_task
    lr = learning_rate if learning_rate is not None else (1e-3 if specialist else 3e-4)
    cfg = {
        "num_steps_per_env": 24,
        # The env resets non-finite worlds itself; rsl-rl's own check is a host sync per step.
        "check_for_nan": False,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "clip_param": 0.2,
            "gamma": 0.99,
            "lam": 0.95,
            "value_loss_coef": 1.0,
            "entropy_coef": 0.01 if specialist else 0.001,
            "learning_rate": lr,
            "max_grad_norm": 1.0,
            "schedule": "adaptive" if specialist else "fixed",
            "desired_kl": 0.01,
            "use_clipped_value_loss": True,
        },
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": list(HIDDEN_DIMS),
            "activation": "elu",
            "obs_normalization": False,
            "distribution_cfg": {
                "class_name": "GaussianDistribution",
                "init_std": 1.0 if specialist else 0.5,
                "std_type": "scalar" if specialist else "log",
            },
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": list(HIDDEN_DIMS), "activation": "elu",
                   "obs_normalization": False},  # fmt: skip
        "multi_gpu": None,
    }
    # PCGrad, CAGrad and the terrain classifier's loss need MultiTaskPPO; the classifier its model class
    if task.actor not in ("mlp", "terrain_inference"):
        raise ValueError(f"unknown actor {task.actor!r}; allowed: mlp, terrain_inference")
    if pcgrad and cagrad:
        raise ValueError("choose one of PCGrad and CAGrad, not both")
    if pcgrad or cagrad or task.actor == "terrain_inference":
        surgery = "pcgrad" if pcgrad else "cagrad" if cagrad else "none"
        cfg["algorithm"].update(class_name="newton_go2.train.pcgrad:MultiTaskPPO", surgery=surgery)
    if task.actor == "terrain_inference":
        cfg["actor"]["class_name"] = "newton_go2.train.models:TerrainInferenceModel"
    return cfg
