"""The seed study's published numbers (facts, for comparison only; never used to compute ours).

``SR_MEAN``: mean episode success rate over 3 seeds, rows = trained policy, columns = evaluated task,
from the seed's committed combined matrix (``../shared/notes/thesis-implementation.md`` 6.1; SPEC.md
quotes the diagonal and the MTL row). ``TRAINING``: how the seed trained (SPEC.md, PPO section).
"""

from __future__ import annotations

TASKS = ("A1", "A2", "B1", "B2", "C2")
SR_MEAN: dict[str, dict[str, float]] = {
    policy: dict(zip(TASKS, row))
    for policy, row in {
        "A1": (0.9867, 0.0064, 0.0003, 0.0000, 0.1596),
        "A2": (0.9573, 0.9653, 0.0921, 0.0000, 0.1497),
        "B1": (1.0000, 0.9818, 0.9659, 0.0837, 0.3219),
        "B2": (0.9226, 0.0049, 0.0036, 0.9997, 0.3317),
        "C2": (0.9822, 0.0748, 0.0400, 0.0482, 0.8993),
        "MTL": (0.9954, 0.9232, 0.9559, 0.6415, 0.3737),
    }.items()
}
TRAINING = "Isaac Lab (PhysX), specialists 1024 envs x 1500 iterations; MTL 4096 envs, four phases (2300 iterations)"


# Issue 6's targets: each specialist on its own task at or above the seed's SR, as SPEC.md states it
# (percent, one decimal; B2's 0.9997 is quoted as 100).
SPECIALIST_TARGET_PCT = {"A1": 98.7, "A2": 96.5, "B1": 96.6, "B2": 100.0, "C2": 89.9}


def meets_specialist_target(task: str, sr: float) -> bool:
    """SR (0..1) of the ``task`` specialist on ``task``, compared at the target's precision."""
    return round(100.0 * sr, 1) >= SPECIALIST_TARGET_PCT[task]
