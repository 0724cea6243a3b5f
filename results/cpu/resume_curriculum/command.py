"""CPU check that a resumed run keeps its terrain curriculum (session 7 fix): B2, 64 envs, started
from the shipped B2_s0 actor (so the robots climb and the curriculum moves; a fresh policy falls at
once and stays on level 0), trained 60 iterations, then resumed for 20 more; prints the mean terrain
level around the resume.

    python results/cpu/resume_curriculum/command.py OUT_DIR
"""

import json
import sys
from pathlib import Path

from newton_go2.train.run import train

out = Path(sys.argv[1])
kw = dict(device="cpu", log_root=out, env_kwargs={"terrain": {"num_cols": 4}}, save_interval=20)
first = train("B2", 64, 60, run_name="B2_resume", init_from="newton_go2/pretrained/B2_s0.pt", **kw)
train("B2", 64, 80, resume=first.run_dir, **kw)
rows = [json.loads(line) for line in (first.run_dir / "progress.jsonl").read_text().splitlines()]
levels = {r["iteration"]: round(r["terrain_level"], 3) for r in rows}
print("mean terrain level by iteration:", {i: levels[i] for i in (0, 20, 40, 55, 58, 59, 60, 61, 62, 70, 79)})
