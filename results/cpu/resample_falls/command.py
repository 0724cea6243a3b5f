"""Which command changes make a flat-ground specialist fall? Plays POLICY on TASK (CPU, deterministic,
N envs, evaluation seed 0, no noise) up to 3 s past the one mid-episode resample (10 s) and, for
every env whose base touches the ground in that window (no observation noise, as the protocol), records the command just before and just
after the resample. Usage: python command.py POLICY TASK N OUT.json"""
import json, sys
import torch
from newton_go2.env.go2_env import Go2Env
from newton_go2.evaluate.evaluator import env_task_cfg, load_eval_policy

policy_path, task, n, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
policy = load_eval_policy(policy_path, "cpu")
env = Go2Env(env_task_cfg(policy.obs_dim, task), n, "cpu", 0, obs_noise=False)  # as evaluate() plays
resample = int(round(env.task.commands.resample_s / env.dt))  # first resample after the reset's draw
obs, fell_at = env.get_observations(), torch.full((n,), -1)
with torch.inference_mode():
    for step in range(1, resample + int(3.0 / env.dt) + 1):
        obs, _, dones, _ = env.step(policy(obs))
        cmd = env.t_step_commands.clone()
        if step == resample - 1:
            before = cmd
        if step == resample + 1:
            after = cmd
        failed = dones & (env.t_terminated != 0) & (fell_at < 0)
        fell_at[failed] = step
# only falls after the resample whose env had not fallen (and been reset) before it
early = (fell_at > 0) & (fell_at <= resample)
late = fell_at > resample
rows = [{"env": int(i), "fell_s_after_resample": round(float(fell_at[i] - resample) * env.dt, 2),
         "cmd_before": [round(v, 3) for v in before[i].tolist()], "cmd_after": [round(v, 3) for v in after[i].tolist()]}
        for i in torch.nonzero(late & ~early).flatten().tolist()]
stand_b, stand_a = before.norm(dim=1) == 0, after.norm(dim=1) == 0
summary = {"policy": policy_path, "task": task, "num_envs": n, "fell_before_resample": int(early.sum()),
           "fell_within_3s_after": len(rows),
           "of_all_envs": {"walk->stand": int((~stand_b & stand_a).sum()), "stand->walk": int((stand_b & ~stand_a).sum()),
                           "stand->stand": int((stand_b & stand_a).sum()), "walk->walk": int((~stand_b & ~stand_a).sum())},
           "falls": rows}
json.dump(summary, open(out, "w"), indent=1)
print({k: v for k, v in summary.items() if k != "falls"})
for r in rows:
    print(r)
