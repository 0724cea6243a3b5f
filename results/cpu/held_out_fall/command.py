"""CPU probe (not protocol numbers): how a shipped policy fails on a held-out terrain. Plays one env
deterministically at a fixed level (``newton_go2.evaluate.play.rollout``) and prints, every 10
policy steps up to the first episode end, the base position, the ground height under the base
(``Terrain.height_at``), the base's height above it, its roll, and the ground under each calf's
origin (the knee), so a fall reads as a fall: a trip off an edge, not a spawn into a box.
    python results/cpu/held_out_fall/command.py CHECKPOINT TASK LEVEL [STEPS]
"""

import sys

import numpy as np

from newton_go2.evaluate.play import rollout
from newton_go2.scenes import go2

CALVES = [go2.BODY_NAMES.index(f"{leg}_calf") for leg in ("FL", "FR", "RL", "RR")]


def roll_deg(q: np.ndarray) -> float:  # body_q quaternion is (x, y, z, w)
    x, y, z, w = q
    return float(np.degrees(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))))


def main(checkpoint: str, task: str, level: int, steps: int = 400) -> None:
    r = rollout(checkpoint, task=task, steps=steps, level=level, num_envs=1)
    terrain, body_q = r["terrain"], r["body_q"]

    def ground(x: float, y: float) -> float:
        return float(terrain.height_at(np.array([x]), np.array([y]))[0])

    ends = np.flatnonzero(r["dones"])
    last = int(ends[0]) if len(ends) else steps  # frame k + 1 after the ending step shows the re-spawn
    print(f"{checkpoint} on {task} level {level}: command (vx, vy, wz) {np.round(r['commands'][0], 2).tolist()}, "
          f"first episode end at step {last if len(ends) else 'none'} of {steps}")
    for k in list(range(0, last, 10)) + [last]:
        x, y, z = body_q[k, 0, :3]
        g = ground(x, y)
        calves = " ".join(f"{ground(*body_q[k, b, :2]):.3f}" for b in CALVES)
        print(f"  step {k:3d}: base xy {x:+.2f} {y:+.2f}  ground {g:.3f}  base above it {z - g:+.3f}  "
              f"roll {roll_deg(body_q[k, 0, 3:]):+4.0f} deg  ground under the calves (FL FR RL RR) {calves}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), *(int(a) for a in sys.argv[4:5]))
