"""CPU check: on the gaps task, where do the distilled student and its C2 teacher fall: at the pit
that rings their spawn platform (every episode's first crossing), or later, in a neighbouring tile?
(Issue 7: MTL-distill-uncapped_s0 reads C2 0.899 against the C2 specialists' 0.963; 67 of its 103
falls on gaps came in the first 5 s.)

A gap tile (``scenes.terrain.gap``) is a 2 m platform ringed by a pit 0.2 x difficulty m wide, the
rest of the 8 m tile flat. Each policy plays C2 under the evaluation protocol (deterministic,
no observation noise, levels 0-9 spread over the envs, one episode each, evaluation seed 0); at
each step the base's Chebyshev distance from its tile's centre is recorded (the ring is square),
and per fall: that distance at the last step, the farthest it had come, and the level.

    python results/cpu/gap_crossings/command.py OUT.json [NUM_ENVS]
"""

import json
import sys
import time

import numpy as np
import torch

import newton_go2.env.go2_env as go2_env
from newton_go2.evaluate.evaluator import evaluate, load_eval_policy

POLICIES = {"MTL-distill-uncapped_s0": "newton_go2/pretrained/MTL-distill-uncapped_s0.pt",
            "C2_s0": "newton_go2/pretrained/C2_s0.pt"}  # the student and its gaps teacher
num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 200
RING_S = 2.0  # [m] from the centre: the platform edge (1 m), the pit (<= 0.2 m wide at level 9 of 0..9) and a body length
envs = []


class Recorded(go2_env.Go2Env):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        envs.append(self)


class Tracked(torch.nn.Module):
    """The policy as it acts, recording each step's distance of every base from its tile's centre."""

    def __init__(self, actor):
        super().__init__()
        self.actor, self.dist = actor, []

    def forward(self, obs):
        sim = envs[-1].sim
        d = np.abs(sim.base_pos.numpy()[:, :2] - sim.origins.numpy()[:, :2]).max(-1)
        self.dist.append(d)
        return self.actor(obs)


go2_env.Go2Env = Recorded  # evaluate() builds its env through the module
out = {}
for name, path in POLICIES.items():
    t0 = time.perf_counter()
    policy = load_eval_policy(path)
    tracked = Tracked(policy.actor)
    policy.actor = tracked
    r = evaluate(policy, "C2", episodes=num_envs, num_envs=num_envs, policy_name=name, checkpoint=path)
    dist, ep = np.stack(tracked.dist), r["episodes"]
    falls = []
    for env, steps, failed, level, alive in zip(ep["env"], ep["steps"], ep["failed"], ep["level"], ep["alive_time_s"]):
        if failed:
            d = dist[:steps, env]
            falls.append({"env": int(env), "level": int(level), "alive_time_s": float(alive),
                          "dist_at_fall": float(d[-1]), "farthest": float(d.max())})
    ring = [f for f in falls if f["farthest"] <= RING_S]
    out[name] = {
        "SR": r["summary"]["SR"], "episodes": len(ep["env"]), "falls": len(falls),
        "dist_at_spawn_max": float(dist[0].max()),  # every env starts on its platform (< 1 m)
        "falls_at_the_first_ring": len(ring),  # never farther than the ring from the centre
        "falls_beyond": len(falls) - len(ring),
        "falls_at_the_first_ring_by_level": np.bincount([f["level"] for f in ring], minlength=10).tolist(),
        "falls_beyond_by_level": np.bincount([f["level"] for f in falls if f["farthest"] > RING_S], minlength=10).tolist(),
        "alive_time_s_median": {"at_the_ring": float(np.median([f["alive_time_s"] for f in ring])) if ring else None,
                                "beyond": float(np.median([f["alive_time_s"] for f in falls if f["farthest"] > RING_S]))
                                if len(falls) > len(ring) else None},
        "wall_s": round(time.perf_counter() - t0, 1), "falls_table": falls,
    }  # fmt: skip
    print(name, {k: v for k, v in out[name].items() if k != "falls_table"}, flush=True)
with open(sys.argv[1], "w") as f:
    json.dump({"num_envs": num_envs, "ring_m": RING_S, **out}, f, indent=1)
