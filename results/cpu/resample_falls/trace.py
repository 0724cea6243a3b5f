"""Trace of five of A1_s0's walk -> stand falls (the first five envs of A1_s0_A1.json), CPU, 1024 envs, seed 0: per
tenth step after the resample (step, base height m, pitch deg, roll deg, foot forces N, max thigh/calf
force N). Usage: python trace.py > trace.txt"""
import json, math
import torch, warp as wp
from newton_go2.env.go2_env import Go2Env
from newton_go2.evaluate.evaluator import env_task_cfg, load_eval_policy
policy = load_eval_policy("newton_go2/pretrained/A1_s0.pt", "cpu")
n = 1024
env = Go2Env(env_task_cfg(policy.obs_dim, "A1"), n, "cpu", 0, obs_noise=False)  # as evaluate() plays
R = int(round(env.task.commands.resample_s / env.dt))
watch = [r["env"] for r in json.load(open("results/cpu/resample_falls/A1_s0_A1.json"))["falls"][:5]]
obs = env.get_observations(); log = {w: [] for w in watch}
fell = torch.full((n,), -1)
with torch.inference_mode():
    for step in range(1, R + 150):
        obs, _, dones, _ = env.step(policy(obs))
        if step >= R - 5:
            q = wp.to_torch(env._q2d).clone()  # root pose (x y z qx qy qz qw) then joints
            ff = wp.to_torch(env.sim.foot_force).clone(); tc = wp.to_torch(env.sim.thigh_calf_force).clone()
            for w in watch:
                if fell[w] < 0:
                    x, y, z, qx, qy, qz, qw = q[w, :7].tolist()
                    pitch = math.degrees(math.asin(max(-1, min(1, 2 * (qw * qy - qz * qx)))))
                    roll = math.degrees(math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)))
                    log[w].append((step - R, round(z, 3), round(pitch, 1), round(roll, 1), [round(v) for v in ff[w].tolist()], round(float(tc[w].max()))))
        f = dones & (env.t_terminated != 0) & (fell < 0); fell[f] = step
for w in watch:
    print("env", w, "fell at", int(fell[w]) - R)
    for r in log[w][::10]: print("  ", r)
    print("  last", log[w][-3:])
