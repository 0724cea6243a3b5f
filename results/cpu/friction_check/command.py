"""A2_s0 and B1_s0 on B1 (rough) with the sliding friction at 0.8 (ours) and 0.6 (the seed's dynamic
coefficient), CPU, 128 episodes each, evaluation seed 0: does friction explain A2's rough-ground SR?"""
import json, sys, time
from newton_go2.evaluate.evaluator import evaluate
out = {}
for pol in ("A2_s0", "B1_s0"):
    for mu in (0.8, 0.6):
        t = time.time()
        r = evaluate(f"newton_go2/pretrained/{pol}.pt", "B1", episodes=128, device="cpu",
                     env_kwargs={"sim": {"friction": mu}}, policy_name=pol)
        out[f"{pol} mu={mu}"] = {k: r["summary"][k] for k in ("SR", "FR")} | {"wall_s": round(time.time() - t, 1)}
        print(pol, mu, out[f"{pol} mu={mu}"], flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=2)
