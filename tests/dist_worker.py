"""Run by torchrun from test_distributed.py: train 2 iterations, then dump this rank's actor weights."""

import os
import sys

import torch

from newton_go2.train.run import load_checkpoint, train

out = sys.argv[1]
result = train("A1", 4, 2, seed=0, device="cpu", log_root=os.path.join(out, "logs"), run_name="dist",
               distributed=True, echo=lambda *a, **k: None)  # fmt: skip
ckpt = load_checkpoint(result.checkpoint)
torch.save(ckpt["actor_state_dict"], os.path.join(out, f"actor_rank{os.environ['RANK']}.pt"))
