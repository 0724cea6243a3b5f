"""Evaluation metrics of the benchmark (SPEC.md, "Evaluation protocol").

For a policy pi evaluated on task q, every completed episode i with T_i policy steps gives

* step success at step t: alive and |cmd_xy - v_xy| <= eps_lin [m/s] and |cmd_wz - w_z| <= eps_ang
  [rad/s], velocities in the base frame (``<=``: the boundary counts as a success);
* r_i = mean step success over the T_i steps (the final step included);
* lin_err_i, ang_err_i = per-episode means of the two errors;
* alive_time_s = T_i * dt, dt = 0.02 s (one policy step);
* failed_i = the episode ended by a termination (base contact), not by the time-out;
* success_i = r_i >= rho_min and not failed_i.

``summarize`` turns a table of such episodes into SR, FR, mean errors, alive time and the outcome
split; ``retention`` gives Delta_q = SR(MTL, q) - SR(specialist_q, q).

``EpisodeAccumulator`` collects the table on the device: per-env running sums updated every policy
step without a host sync, and preallocated (N, K) slots, one per env and episode, because every env
contributes exactly K episodes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from newton_go2.tasks import HELD_OUT_BASE

POLICY_DT_S: float = 0.02
"""Policy step [s]: 4 physics steps of 0.005 s."""

TASKS: tuple[str, ...] = ("A1", "A2", "B1", "B2", "C2")
"""The benchmark's tasks, in the order tables and figures use."""
HELD_OUT_TASKS: tuple[str, ...] = tuple(HELD_OUT_BASE)
"""Evaluation-only tasks on held-out terrains (``tasks.HELD_OUT_BASE``); after ``TASKS`` in tables."""
EVAL_TASKS: tuple[str, ...] = TASKS + HELD_OUT_TASKS

EPISODE_COLUMNS: tuple[str, ...] = (
    "env", "episode", "level", "steps", "step_ratio",
    "lin_err", "ang_err", "alive_time_s", "failed", "success",
)
"""Columns of the episode table (a dict of equally long lists)."""


@dataclass(frozen=True)
class Thresholds:
    """Success thresholds of one task.

    eps_lin: bound on |cmd_xy - v_xy| [m/s]; eps_ang: bound on |cmd_wz - w_z| [rad/s];
    rho_min: least fraction of successful steps for a successful episode [-].
    """

    eps_lin: float
    eps_ang: float
    rho_min: float


THRESHOLDS: dict[str, Thresholds] = {
    "A1": Thresholds(eps_lin=0.20, eps_ang=0.40, rho_min=0.85),
    "A2": Thresholds(eps_lin=0.25, eps_ang=0.50, rho_min=0.80),
    "B1": Thresholds(eps_lin=0.35, eps_ang=0.60, rho_min=0.75),
    "B2": Thresholds(eps_lin=0.40, eps_ang=0.70, rho_min=0.70),
    "C2": Thresholds(eps_lin=0.45, eps_ang=0.75, rho_min=0.65),
}
THRESHOLDS.update({name: THRESHOLDS[base] for name, (base, _) in HELD_OUT_BASE.items()})  # the base task's


def step_errors(cmd: torch.Tensor, lin_vel_b: torch.Tensor, ang_vel_b: torch.Tensor):
    """Per-env tracking errors of one step: (|cmd_xy - v_xy| [m/s], |cmd_wz - w_z| [rad/s]).

    cmd (N, 3) = (vx, vy, wz); lin_vel_b, ang_vel_b (N, 3) in the base frame. Computed in float64.
    """
    cmd = cmd.to(torch.float64)
    lin_err = torch.linalg.vector_norm(cmd[:, :2] - lin_vel_b[:, :2].to(torch.float64), dim=1)
    ang_err = torch.abs(cmd[:, 2] - ang_vel_b[:, 2].to(torch.float64))
    return lin_err, ang_err


def step_success(lin_err: torch.Tensor, ang_err: torch.Tensor, alive: torch.Tensor,
                 thresholds: Thresholds) -> torch.Tensor:
    """Step success (N bool): alive and lin_err <= eps_lin and ang_err <= eps_ang."""
    return alive & (lin_err <= thresholds.eps_lin) & (ang_err <= thresholds.eps_ang)


class EpisodeAccumulator:
    """Collects K completed episodes from each of N envs, on the envs' device.

    Call :meth:`step` once per policy step. Nothing in it reads a value back to the host: the
    running sums live in (N,) tensors and a finished episode is written into slot (env, k) of
    preallocated (N, K) tensors, k = the number of episodes that env has finished so far. An env
    that has filled its K slots is ignored from then on, so every env contributes the same number
    of episodes however fast it fails (no bias towards failing envs).

    The step on which ``done`` is set is the episode's last step and is counted; pass the
    velocities and command of that step (before any auto-reset overwrote them).
    """

    def __init__(self, num_envs: int, episodes_per_env: int, thresholds: Thresholds,
                 device: torch.device | str = "cpu", dt: float = POLICY_DT_S,
                 levels: torch.Tensor | Sequence[int] | None = None):
        """num_envs N, episodes_per_env K >= 1, dt the policy step [s]; levels (N,) the terrain
        level of each env (recorded with its episodes unless :meth:`step` gets ``level``)."""
        if num_envs < 1 or episodes_per_env < 1:
            raise ValueError("num_envs and episodes_per_env must be >= 1")
        self.num_envs, self.episodes_per_env = int(num_envs), int(episodes_per_env)
        self.thresholds, self.dt, self.device = thresholds, float(dt), torch.device(device)
        n, k, dev = self.num_envs, self.episodes_per_env, self.device
        f64 = dict(dtype=torch.float64, device=dev)
        i64 = dict(dtype=torch.int64, device=dev)
        self.levels = (torch.zeros(n, **i64) if levels is None
                       else torch.as_tensor(levels, **i64).reshape(n).clone())
        self._rows = torch.arange(n, device=dev)
        self.episodes_done = torch.zeros(n, **i64)
        self._steps, self._succ = torch.zeros(n, **i64), torch.zeros(n, **i64)
        self._lin, self._ang = torch.zeros(n, **f64), torch.zeros(n, **f64)
        self.slot_steps, self.slot_succ = torch.zeros(n, k, **i64), torch.zeros(n, k, **i64)
        self.slot_lin, self.slot_ang = torch.zeros(n, k, **f64), torch.zeros(n, k, **f64)
        self.slot_level = torch.zeros(n, k, **i64)
        self.slot_failed = torch.zeros(n, k, dtype=torch.bool, device=dev)

    def step(self, cmd: torch.Tensor, lin_vel_b: torch.Tensor, ang_vel_b: torch.Tensor,
             done: torch.Tensor, failed: torch.Tensor, counting: torch.Tensor | None = None,
             level: torch.Tensor | None = None) -> None:
        """Add one policy step of all envs.

        cmd (N, 3) [m/s, m/s, rad/s]; lin_vel_b, ang_vel_b (N, 3) base frame [m/s], [rad/s];
        done (N bool): the episode ended on this step; failed (N bool, read only where done): it
        ended by a termination (base contact), not a time-out, so the env is not alive on this
        step and the episode is a failure; counting (N bool,
        default all): envs whose steps count; level (N int, optional): the level of each env's
        current episode. Envs that already finished K episodes are ignored whatever ``counting``.
        """
        active = self.episodes_done < self.episodes_per_env
        if counting is not None:
            active = active & counting.to(device=self.device, dtype=torch.bool)
        done = done.to(device=self.device, dtype=torch.bool)
        failed = failed.to(device=self.device, dtype=torch.bool) & done
        lin_err, ang_err = step_errors(cmd.to(self.device), lin_vel_b.to(self.device),
                                       ang_vel_b.to(self.device))
        ok = step_success(lin_err, ang_err, ~failed, self.thresholds)
        self._steps += active.to(torch.int64)
        self._succ += (active & ok).to(torch.int64)
        self._lin += torch.where(active, lin_err, torch.zeros_like(lin_err))
        self._ang += torch.where(active, ang_err, torch.zeros_like(ang_err))
        lvl = self.levels if level is None else level.to(device=self.device, dtype=torch.int64)
        self._finish(active & done, failed, lvl)

    def _finish(self, finish: torch.Tensor, failed: torch.Tensor, level: torch.Tensor) -> None:
        """Copy the running sums of finishing envs into their next slot and clear them."""
        k = self.episodes_done.clamp(max=self.episodes_per_env - 1)
        idx = (self._rows, k)
        for slot, value in ((self.slot_steps, self._steps), (self.slot_succ, self._succ),
                            (self.slot_lin, self._lin), (self.slot_ang, self._ang),
                            (self.slot_level, level), (self.slot_failed, failed)):
            slot[idx] = torch.where(finish, value, slot[idx])
        self.episodes_done += finish.to(torch.int64)
        for running in (self._steps, self._succ, self._lin, self._ang):
            running.masked_fill_(finish, 0)

    def is_complete(self) -> bool:
        """True once every env has finished its K episodes (one host sync)."""
        return bool((self.episodes_done >= self.episodes_per_env).all().item())

    def episode_table(self) -> dict[str, list]:
        """The completed episodes as a dict of lists (``EPISODE_COLUMNS``), env-major order."""
        done = self.episodes_done.cpu()
        filled = torch.arange(self.episodes_per_env)[None, :] < done[:, None]
        env, ep = torch.nonzero(filled, as_tuple=True)
        steps = self.slot_steps.cpu()[env, ep]
        return build_episode_table(
            env=env.tolist(), episode=ep.tolist(), level=self.slot_level.cpu()[env, ep].tolist(),
            steps=steps.tolist(), success_steps=self.slot_succ.cpu()[env, ep].tolist(),
            lin_err_sum=self.slot_lin.cpu()[env, ep].tolist(),
            ang_err_sum=self.slot_ang.cpu()[env, ep].tolist(),
            failed=self.slot_failed.cpu()[env, ep].tolist(), thresholds=self.thresholds,
            dt=self.dt)


def build_episode_table(env, episode, level, steps, success_steps, lin_err_sum, ang_err_sum,
                        failed, thresholds: Thresholds, dt: float = POLICY_DT_S) -> dict[str, list]:
    """Episode table from per-episode sums (equal-length sequences of Python numbers).

    steps T_i, success_steps, and error sums [m/s, rad/s] over the T_i steps; dt [s].
    """
    table: dict[str, list] = {c: [] for c in EPISODE_COLUMNS}
    for row in zip(env, episode, level, steps, success_steps, lin_err_sum, ang_err_sum, failed):
        e, k, lvl, t, s, lin, ang, f = row
        t = int(t)
        ratio = int(s) / t if t else 0.0
        table["env"].append(int(e))
        table["episode"].append(int(k))
        table["level"].append(int(lvl))
        table["steps"].append(t)
        table["step_ratio"].append(ratio)
        table["lin_err"].append(float(lin) / t if t else 0.0)
        table["ang_err"].append(float(ang) / t if t else 0.0)
        table["alive_time_s"].append(t * dt)
        table["failed"].append(bool(f))
        table["success"].append(bool(ratio >= thresholds.rho_min and not f))
    return table


def stored_episode_table(table: Mapping[str, Sequence], digits: int = 6) -> dict[str, list]:
    """The episode table as written to an evaluation's JSON: floats kept to ``digits`` significant
    digits (a ratio of steps or a mean error needs no 17), ints and bools as they are; about a
    quarter off each result file, all of which travel to every GPU call. ``summarize`` runs on the
    full-precision table before this."""
    def short(v):
        return float(f"{v:.{digits}g}") if isinstance(v, float) else v

    return {k: [short(v) for v in col] for k, col in table.items()}


def _columns(episodes) -> Mapping[str, Sequence]:
    """Accept the episode table (dict of lists) or a sequence of per-episode dicts."""
    if isinstance(episodes, Mapping):
        return episodes
    rows = list(episodes)
    return {c: [r[c] for r in rows] for c in EPISODE_COLUMNS if rows and c in rows[0]}


def _mean(values: Sequence) -> float:
    """Exactly rounded mean of Python numbers (math.fsum), so the result is order-independent."""
    return math.fsum(float(v) for v in values) / len(values)


def summarize(episodes) -> dict:
    """Summary of an episode table (dict of lists, or a list of episode dicts).

    Returns n_episodes, SR, FR, success_step_ratio (mean r_i), mean_lin_err [m/s], mean_ang_err
    [rad/s] (per-episode means, then the mean over episodes), mean_alive_time_s [s] and
    outcomes = {success, survived_no_success, failed} (fractions summing to 1). With no episode
    every metric is None. Plain float math, so equal inputs give byte-identical JSON.
    """
    cols = _columns(episodes)
    n = len(cols.get("success", ()))
    if n == 0:
        return {"n_episodes": 0, "SR": None, "FR": None, "success_step_ratio": None,
                "mean_lin_err": None, "mean_ang_err": None, "mean_alive_time_s": None,
                "outcomes": {"success": None, "survived_no_success": None, "failed": None}}
    n_success = sum(1 for s in cols["success"] if s)
    n_failed = sum(1 for f in cols["failed"] if f)
    if any(s and f for s, f in zip(cols["success"], cols["failed"])):
        raise ValueError("an episode cannot be both failed and successful")
    return {
        "n_episodes": n,
        "SR": n_success / n,
        "FR": n_failed / n,
        "success_step_ratio": _mean(cols["step_ratio"]),
        "mean_lin_err": _mean(cols["lin_err"]),
        "mean_ang_err": _mean(cols["ang_err"]),
        "mean_alive_time_s": _mean(cols["alive_time_s"]),
        "outcomes": {"success": n_success / n,
                     "survived_no_success": (n - n_success - n_failed) / n,
                     "failed": n_failed / n},
    }


def retention(sr_mtl: Mapping[str, float], sr_specialist: Mapping[str, float]) -> dict[str, float]:
    """Delta_q = SR(MTL, q) - SR(specialist_q, q) for every task q in both mappings.

    Tasks come in ``TASKS`` order, then any others sorted; negative = the MTL policy is worse.
    """
    common = [q for q in sr_mtl if q in sr_specialist]
    order = [q for q in TASKS if q in common] + sorted(q for q in common if q not in TASKS)
    return {q: float(sr_mtl[q]) - float(sr_specialist[q]) for q in order}
