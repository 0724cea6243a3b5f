"""Automatic task scheduling for multi-task training (``--schedule auto``): no manual phases.

Every iteration the training-time success rate of each task (the evaluation protocol's rule,
measured on the episodes that just finished) updates two moving averages. Terrain types are then
sampled in proportion to the task's gap to a target success rate plus its learning progress (the
gap between a fast and a slow average, as in teacher-student curricula), with a floor per type so
no task is forgotten; a task's level cap rises one level once it is above target and falls when it
drops far below. Shares and caps reach the env through ``Go2Env.set_sampling`` and act at resets.

The success rate read is each env's latest finished episode (``Task/<name>/latest_success_rate``,
one outcome per env as the evaluation protocol counts), not the pool of episodes that finished in
the iteration: that pool over-weights envs that fall quickly, since they finish more episodes (0.69
where 90 % of envs succeed and 10 % fall at a quarter of the episode), and with a median of 19
stairs episodes an iteration it was mostly noise (MTL-distill_s0, session 7: per-iteration stairs
success 0.0-1.0, its level cap between 0 and 7). A cap moves at most once per ``cap_every``
iterations (training sets one episode length), so each change is judged on episodes played under it.

After every (re)start all envs begin their episodes together, so for one episode length only
failed episodes can finish and the success rate measured on them reads 0 whatever the policy can
do. The schedule therefore holds its shares and caps for ``warmup`` iterations after each start
(training sets it to one episode length): without that, each resumed chunk cut the caps by up to
four levels (seen in MTL-distill_s0, session 7). A resume that continues every env's episode
(``Go2Env.restore_episodes``) is no new start: ``keep_warm`` goes on counting from the saved state.

``auto-uncapped`` (``adapt_caps=False``) keeps the shares but no per-task level ceiling: each env's
terrain curriculum alone moves it up and down, as a specialist's does. Meant for distillation,
where a teacher labels every level, so the student need not be held back from hard ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from newton_go2 import tasks as T


@dataclass
class AutoSchedule:
    target: float = 0.9  # success rate at which a task stops needing extra samples
    floor: float = 0.05  # minimum share of every terrain type
    fast: float = 0.7  # EMA factors (per iteration) of the fast and slow success averages
    slow: float = 0.95
    min_episodes: int = 8  # fewer envs with an outcome (or finished episodes): keep the previous estimate
    initial_cap: int = 2
    max_cap: int = 9
    cap_every: int | None = None  # iterations between cap changes of a task; None: as warmup (or 10)
    warmup: int | None = None  # iterations after each (re)start to hold still; None: one episode length
    adapt_caps: bool = True  # False: every cap stays at max_cap and each env's curriculum alone sets its level
    name: str = "auto"
    sr_fast: dict = field(default_factory=dict)
    sr_slow: dict = field(default_factory=dict)
    caps: dict = field(default_factory=dict)
    shares: dict = field(default_factory=dict)
    calls: int = 0
    since_start: int = 0  # iterations since the envs last started together (kept; see keep_warm)

    STATE = ("sr_fast", "sr_slow", "caps", "shares", "calls", "since_start")  # online state, not settings

    def start(self, terrain_types) -> tuple[dict, dict]:
        """Initial shares (uniform) and caps for the types of the env's terrain."""
        self.types = tuple(terrain_types)
        cap = self.initial_cap if self.adapt_caps else self.max_cap
        self.caps = {T.TASK_OF_TERRAIN[t]: cap for t in self.types}
        self.shares = {t: 1.0 / len(self.types) for t in self.types}
        self.since_start = 0
        return dict(self.shares), dict(self.caps)

    def update(self, log: dict) -> tuple[dict, dict]:
        """New (shares, caps) from one iteration's log (``Task/<name>/success_rate`` and ``/episodes``);
        the current ones, untouched, during the warm-up after a start."""
        self.since_start += 1
        if self.since_start <= (self.warmup or 0):
            return dict(self.shares), dict(self.caps)
        weights = {}
        self.calls += 1
        for terrain in self.types:
            task = T.TASK_OF_TERRAIN[terrain]
            # one outcome per env where the env logs it; else the episodes that finished this iteration
            latest = f"Task/{task}/latest_envs" in log
            count, key = ("latest_envs", "latest_success_rate") if latest else ("episodes", "success_rate")
            if log.get(f"Task/{task}/{count}", 0.0) >= self.min_episodes:
                sr = log[f"Task/{task}/{key}"]
                self.sr_fast[task] = sr if task not in self.sr_fast else self.fast * self.sr_fast[task] + (1 - self.fast) * sr
                self.sr_slow[task] = sr if task not in self.sr_slow else self.slow * self.sr_slow[task] + (1 - self.slow) * sr
            sr_f, sr_s = self.sr_fast.get(task, 0.0), self.sr_slow.get(task, 0.0)
            weights[terrain] = max(self.target - sr_f, 0.0) + abs(sr_f - sr_s)
            if self.adapt_caps and task in self.sr_fast and self.calls % (self.cap_every or self.warmup or 10) == 0:
                if sr_f > self.target:
                    self.caps[task] = min(self.caps[task] + 1, self.max_cap)
                elif sr_f < self.target - 0.3:
                    self.caps[task] = max(self.caps[task] - 1, 0)
        w = np.array([weights[t] for t in self.types])
        k = len(self.types)
        spread = w / w.sum() if w.sum() > 0 else np.full(k, 1.0 / k)
        shares = self.floor + (1.0 - k * self.floor) * spread
        self.shares = dict(zip(self.types, shares.tolist()))
        return dict(self.shares), dict(self.caps)

    def state(self) -> dict:
        """What a checkpoint keeps so a resumed run continues the same schedule."""
        # plain floats and ints only: checkpoints load with torch.load(weights_only=True)
        return {"sr_fast": {k: float(v) for k, v in self.sr_fast.items()},
                "sr_slow": {k: float(v) for k, v in self.sr_slow.items()},
                "caps": {k: int(v) for k, v in self.caps.items()}, "calls": int(self.calls),
                "shares": {k: float(v) for k, v in self.shares.items()},
                "since_start": int(self.since_start)}  # fmt: skip

    def restore(self, state: dict) -> tuple[dict, dict]:
        """Continue from a checkpoint's ``state()``; returns the (shares, caps) to resume with."""
        self.sr_fast, self.sr_slow = dict(state["sr_fast"]), dict(state["sr_slow"])
        self.caps, self.calls = dict(state["caps"]), int(state["calls"])
        self.shares = dict(state.get("shares") or self.shares)  # checkpoints before session 7 kept none
        self.since_start = 0  # every env re-spawns at a resume, unless keep_warm says otherwise
        return dict(self.shares), dict(self.caps)

    def keep_warm(self, state: dict) -> None:
        """The resume continues every env's episode: no new warm-up, the count since the envs last
        started together goes on from ``state`` (checkpoints before session 52 kept none: 0)."""
        self.since_start = int(state.get("since_start", 0))
