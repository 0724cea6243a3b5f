"""Training: rsl-rl PPO on ``Go2Env`` with run folders, atomic checkpoints, resume and time limits.

The loop is ours (rollout -> returns -> update -> log -> save), built on rsl-rl's PPO and models,
so that iteration numbers stay exact across resumes (``model_<it>.pt`` holds iteration ``it`` done),
reward annealing and schedules act between iterations, and a stop (Ctrl-C or SIGTERM, ``--time-limit``)
ends the run at an iteration boundary with a checkpoint of it.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime
import io
import json
import math
import os
import pickle
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import torch

from newton_go2 import tasks as T
from newton_go2.kernels.terms import obs_dim
from newton_go2.train.auto_schedule import AutoSchedule
from newton_go2.train.config import ppo_cfg
from newton_go2.train.distill import distill_cfg
from newton_go2.util import append_chunk, atomic_write_bytes, atomic_write_json, gpu_name

CHECKPOINT_RE = re.compile(r"model_(\d+)\.pt$")
# infos a resume needs and a shipped policy does not: the curriculum, the auto schedule, and (one
# process) every env's episode in progress, the running episode returns and the torch random stream
RUN_STATE_KEYS = ("env_state", "auto_schedule", "episodes", "episode_return", "torch_rng")


@contextlib.contextmanager
def stop_requests(echo):
    """A list that SIGINT (Ctrl-C) or SIGTERM appends the signal's name to, for the loop to stop
    after the iteration in progress and save it; a second Ctrl-C stops at once (KeyboardInterrupt).
    Off (an empty list) outside the main thread; a distributed run stops where any rank was asked
    (``any_rank``)."""
    requested: list[str] = []

    def handler(signum, frame):
        if requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        requested.append(signal.Signals(signum).name)
        echo(f"{requested[-1]}: stopping after this iteration (Ctrl-C again to stop at once)")

    if threading.current_thread() is not threading.main_thread():
        yield requested
        return
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield requested
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def default_num_envs(task: T.TaskCfg) -> int:
    """Worlds of a fresh run (SPEC.md): 1024 for a specialist, 4096 for the multi-task policy."""
    return 4096 if task.multi_task else 1024


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = [(int(m.group(1)), p) for p in Path(run_dir).glob("model_*.pt") if (m := CHECKPOINT_RE.search(p.name))]
    return max(found)[1] if found else None


def is_finished(run_dir: str | Path) -> bool:
    """True when a run folder's newest checkpoint is the last iteration its config.json asks for
    (a resume that raises --max-iterations moves that target)."""
    run_dir = Path(run_dir)
    ckpt = latest_checkpoint(run_dir)
    if ckpt is None or not (run_dir / "config.json").is_file():
        return False
    target = json.loads((run_dir / "config.json").read_text())["max_iterations"]
    return load_checkpoint(ckpt)["iter"] + 1 >= target


def actor_state(ckpt: dict) -> dict:
    """The acting policy's weights: the PPO actor, or a distilled student."""
    for key in ("actor_state_dict", "student_state_dict"):
        if key in ckpt:
            return ckpt[key]
    raise ValueError(f"checkpoint has no actor weights (keys: {sorted(ckpt)})")


def with_actor(ckpt: dict) -> dict:
    """The checkpoint with ``actor_state_dict`` set (a distilled student's weights become the actor);
    ValueError when it holds no policy."""
    return {**ckpt, "actor_state_dict": actor_state(ckpt)}


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """A checkpoint as saved here; tensors and plain data only (``weights_only=True``)."""
    path = Path(path)
    if path.is_dir():
        found = latest_checkpoint(path)
        if found is None:
            raise ValueError(f"no model_<iteration>.pt checkpoint in {path}")
        path = found
    if not path.exists():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        return torch.load(path, weights_only=True, map_location=map_location)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as e:  # torch's own message runs to many lines
        raise ValueError(f"cannot load checkpoint {path}: not a torch.save file of tensors and plain data "
                         f"({type(e).__name__})") from None  # fmt: skip


def anneal_weights(task: T.TaskCfg, iteration: int, max_iterations: int) -> dict | None:
    """Reward weights at ``iteration`` for a task with annealed terms (None if it has none)."""
    if not task.anneal:
        return None
    weights = dict(task.rewards.weights)
    for a in task.anneal:
        frac = min(1.0, iteration / max(1.0, a.fraction * max_iterations))
        weights[a.term] = a.start + frac * (task.rewards.weights[a.term] - a.start)
    return weights


def rng_state(device: str) -> dict:
    """torch's random streams (action noise, mini-batch order), for a checkpoint."""
    state = {"cpu": torch.get_rng_state()}
    if str(device).startswith("cuda"):
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict, device: str) -> None:
    """Continue the streams ``rng_state`` saved (the CUDA one on a CUDA device)."""
    torch.set_rng_state(state["cpu"])
    if "cuda" in state and str(device).startswith("cuda"):
        torch.cuda.set_rng_state(state["cuda"], device)


def _git_sha() -> str | None:
    """The commit of the code, with "-dirty" when the working tree differs from it (a copied tree,
    such as the GPU machine's, may carry an older .git than its files). ``NG2_GIT_SHA``, when set,
    is taken instead: the commit the copied files came from, named by whoever copied them."""
    if os.environ.get("NG2_GIT_SHA"):
        return os.environ["NG2_GIT_SHA"]
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=40"], capture_output=True,
                             text=True, timeout=10, cwd=Path(__file__).parent)  # fmt: skip
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def init_distributed(device: str) -> tuple[int, int, str]:
    """Join the torchrun process group (NCCL on GPU, gloo on CPU); returns (rank, world size, device)."""
    import os

    import torch.distributed as dist

    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        raise ValueError("--distributed needs torchrun (RANK and WORLD_SIZE are not set); e.g. "
                         "torchrun --nproc-per-node 2 -m newton_go2 train --distributed ...")  # fmt: skip
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    if device.startswith("cuda"):
        device = f"cuda:{local}"
        torch.cuda.set_device(local)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return rank, world, device


def end_distributed() -> None:
    """Leave the process group once every rank is done: a group left to interpreter exit can abort a
    rank (gloo: "terminate called without an active exception") after its work was saved."""
    import torch.distributed as dist

    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def any_rank(flag: bool, device: str) -> bool:
    """True on every rank where ``flag`` is true on any: a stop decided on one rank's own clock or
    signal must stop all ranks at the same iteration, or their collectives would no longer match."""
    import torch.distributed as dist

    t = torch.tensor([float(flag)], device=device)  # the rank's own device (NCCL reduces on the GPU)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


@dataclasses.dataclass
class TrainResult:
    run_dir: Path
    last_iteration: int
    checkpoint: Path | None
    env_steps: int
    wall_s: float


FINISH_GRACE = 0.1  # of the time limit: a run this close to its last iteration finishes instead of stopping


def out_of_time(time_limit_s: float | None, elapsed_s: float, loop_s: float, done: int, left: int) -> bool:
    """Whether a chunk stops for its time limit after an iteration: once past the limit, unless the
    ``left`` iterations, at this chunk's pace (``loop_s`` for the ``done`` ones), fit in FINISH_GRACE
    of the limit. A run a few iterations short of its end then finishes and is evaluated in the same
    call, instead of leaving both to another (C2_s2 in session 59 stopped 11 iterations, 5 s, short)."""
    if time_limit_s is None or elapsed_s <= time_limit_s:
        return False
    return left * loop_s / max(done, 1) > FINISH_GRACE * time_limit_s


def train(task: str, num_envs: int | None, max_iterations: int, seed: int | None = None, device: str = "cpu", *,
          log_root: str | Path = "logs", run_name: str | None = None, resume: str | Path | None = None,
          init_from: str | Path | None = None, save_interval: int = 50, time_limit_s: float | None = None,
          env_kwargs: dict | None = None, schedule=None, distributed: bool = False, pcgrad: bool = False,
          cagrad: bool = False, torch_compile: str | None = None, note: str | None = None,
          distill_from: dict[str, str] | None = None, echo=print) -> TrainResult:  # fmt: skip
    """Train ``task`` until iteration ``max_iterations`` (total, counting resumed ones) or the time limit.

    ``schedule`` (a ``train.schedule.Schedule``) switches terrain shares, level cap, learning rate and
    task overrides at its phase boundaries; its phases are written to the run folder's phases.json.
    Each call (a chunk of a resumed run) appends one line to the run folder's chunks.jsonl: its
    iterations, GPU, wall-clock, date and ``note`` (e.g. that other runs shared the GPU).
    ``distill_from`` ({task: specialist checkpoint}, multi-task only) trains the actor by
    distillation from the specialists instead of PPO (``train.distill``); a resume keeps its teachers.
    ``num_envs`` and ``seed`` default to 1024 (multi-task 4096) and 0; a resume keeps the run's own
    and refuses others.
    """
    from rsl_rl.algorithms import PPO
    from torch.utils.tensorboard import SummaryWriter

    from newton_go2.env.go2_env import Go2Env

    t_start = time.perf_counter()
    cfg_task = T.load_task(task)
    if distill_from and (pcgrad or cagrad or init_from is not None):  # before any env is built
        raise ValueError("distillation takes no --pcgrad, --cagrad or --init-from (the student starts fresh)")
    # read before any env is built, so a bad file fails at once rather than after the set-up
    init_ckpt = with_actor(load_checkpoint(init_from)) if init_from is not None and resume is None else None
    rank, world = 0, 1
    if distributed:
        rank, world, device = init_distributed(device)
        if rank != 0:
            echo = lambda *a, **k: None  # noqa: E731  (rank 0 logs and writes the run folder)
    resume_ckpt = None
    if resume is not None:
        run_dir = Path(resume)
        if not (run_dir / "config.json").exists():
            raise ValueError(f"--resume {run_dir}: not a run folder (no config.json)")
        saved = json.loads((run_dir / "config.json").read_text())
        if saved["task"] != task:
            raise ValueError(f"--resume {run_dir} trained task {saved['task']}, not {task}")
        # a resume keeps what the run was started with: (option, the run's, this call's, given at all)
        kept = [("--num-envs", saved.get("num_envs"), num_envs, num_envs is not None),
                ("--seed", saved.get("seed"), seed, seed is not None),
                ("--init-from", saved.get("init_from"), init_from and str(init_from), init_from is not None),
                ("--schedule", (saved.get("schedule") or {}).get("name"), getattr(schedule, "name", None), True),
                ("gradient surgery", saved["ppo"]["algorithm"].get("surgery", "none"),
                 "pcgrad" if pcgrad else "cagrad" if cagrad else "none", True)]  # fmt: skip
        for option, had, asked, given in kept:
            if given and had != asked:
                raise ValueError(f"--resume {run_dir} was started with {option} {'none' if had is None else had}, "
                                 f"not {'none' if asked is None else asked}; a resume keeps it")  # fmt: skip
        num_envs, seed = saved["num_envs"], saved["seed"]
        saved_teachers = (saved["ppo"].get("teacher") or {}).get("checkpoints")
        if saved_teachers and distill_from and dict(distill_from) != saved_teachers:
            raise ValueError(f"--resume {run_dir} distils from {saved_teachers}; its teachers cannot change")
        if distill_from and not saved_teachers:
            raise ValueError(f"--resume {run_dir} is a PPO run; it cannot switch to distillation")
        distill_from = saved_teachers or distill_from
        found = latest_checkpoint(run_dir)
        resume_ckpt = load_checkpoint(found) if found else None
    else:
        num_envs = num_envs or default_num_envs(cfg_task)
        seed = 0 if seed is None else seed
        stamp = datetime.datetime.now().strftime("%Y%m%d_%H%M%S")
        run_dir = Path(log_root) / task / (run_name or f"{stamp}_s{seed}")
        if latest_checkpoint(run_dir) is not None:
            raise ValueError(f"run folder {run_dir} already has checkpoints; use --resume {run_dir}")
    if rank != 0:  # other ranks write nothing; their files go to a scratch folder
        import tempfile

        run_dir = Path(tempfile.mkdtemp(prefix=f"newton_go2_rank{rank}_"))
    run_dir.mkdir(parents=True, exist_ok=True)

    seed += rank  # each rank its own worlds and random streams, on a resume too (rank 0: the run's seed)
    torch.manual_seed(seed)
    np.random.seed(seed)
    env = Go2Env(cfg_task, num_envs, device, seed, **(env_kwargs or {}))
    # set-up counts against --time-limit: its share of a chunk is worth seeing in the log
    echo(f"env ready: {num_envs} envs on {env.device}, {time.perf_counter() - t_start:.1f} s after start")
    if distributed:  # episode statistics summed over ranks: one log, one auto schedule for all
        env.reduce_stats = torch.distributed.all_reduce
    cfg = ppo_cfg(cfg_task, pcgrad=pcgrad, cagrad=cagrad)
    algorithm = PPO
    if distill_from:
        from rsl_rl.algorithms import Distillation

        cfg, algorithm = distill_cfg(cfg_task, distill_from, cfg), Distillation
        if cfg["teacher"]["task_names"] != list(env.task_names):
            raise ValueError(f"teachers {cfg['teacher']['task_names']} do not match the env's tasks {env.task_names}")
    if distributed:
        cfg["multi_gpu"] = {"global_rank": rank, "local_rank": rank, "world_size": world}
    alg = algorithm.construct_algorithm(env.get_observations(), env, copy.deepcopy(cfg), env.device)
    if torch_compile is not None:  # torch.compile of actor and critic (opt-in; the update is launch-bound)
        alg.compile(torch_compile)
    start_it, wall_before = 0, 0.0
    if resume_ckpt is not None:
        alg.load(resume_ckpt, None, strict=True)
        if hasattr(alg, "learning_rate"):  # PPO's adaptive rate, kept in the optimiser state: without
            alg.learning_rate = alg.optimizer.param_groups[0]["lr"]  # this a resume restarted it at 1e-3
        start_it = int(resume_ckpt["iter"]) + 1
        wall_before = float((resume_ckpt.get("infos") or {}).get("wall_s", 0.0))
        echo(f"resumed {run_dir} at iteration {start_it}, learning rate {alg.optimizer.param_groups[0]['lr']:.6g}")
    elif init_ckpt is not None:
        ckpt = init_ckpt
        # weights only: the optimiser and the iteration count start fresh (the seed's code did not);
        # a shipped weights-only checkpoint has no critic, which then starts fresh too, and a
        # distilled student becomes the actor (PPO fine-tuning of a distilled policy)
        with_critic = "critic_state_dict" in ckpt
        alg.load(ckpt, {"actor": True, "critic": with_critic}, strict=True)
        echo(f"initialised from {init_from} (weights only{'' if with_critic else '; actor only, fresh critic'})")
    if distributed:
        alg.broadcast_parameters()  # every rank starts from rank 0's weights

    meta = {
        "task": task, "num_envs": num_envs, "seed": seed, "device": env.device, "max_iterations": max_iterations,
        "obs_dim": obs_dim(cfg_task.conditioned), "conditioned": cfg_task.conditioned, "ppo": cfg,
        "task_cfg": dataclasses.asdict(cfg_task), "git_sha": _git_sha(), "init_from": str(init_from) if init_from else None,
        "gpu": gpu_name(env.device),
        "world_size": world, "torch_compile": torch_compile,
    }  # fmt: skip
    auto = schedule if isinstance(schedule, AutoSchedule) else None
    if auto is not None:
        if auto.warmup is None:  # until one episode length has passed only failed episodes can finish
            auto.warmup = math.ceil(env.max_episode_length / cfg["num_steps_per_env"])
        if auto.cap_every is None:  # a cap change shows in the latest outcomes after one episode
            auto.cap_every = auto.warmup
        meta["schedule"] = {k: v for k, v in dataclasses.asdict(auto).items() if k not in AutoSchedule.STATE}
        shares, caps = auto.start(env.terrain.types)
        if resume_ckpt is not None and "auto_schedule" in (resume_ckpt.get("infos") or {}):
            shares, caps = auto.restore(resume_ckpt["infos"]["auto_schedule"])
        env.set_sampling(shares, caps)
        schedule = None
    elif schedule is not None:
        meta["schedule"] = {"name": schedule.name, "phases": [dataclasses.asdict(p) for p in schedule.phases]}
        atomic_write_json(run_dir / "phases.json", schedule.boundaries())
    if resume_ckpt is None:
        atomic_write_json(run_dir / "config.json", meta)
    elif rank == 0 and saved.get("max_iterations") != max_iterations:  # a resume may move the target
        atomic_write_json(run_dir / "config.json", {**saved, "max_iterations": max_iterations})
    infos = {k: meta[k] for k in ("task", "seed", "num_envs", "obs_dim", "conditioned")}
    if cfg_task.history_len:  # the actor reads the "history" group: evaluation must build it too
        infos["history_len"] = cfg_task.history_len
    writer = SummaryWriter(str(run_dir))
    steps_per_it = cfg["num_steps_per_env"] * env.num_envs * world

    def save(it: int) -> Path:
        data = alg.save()
        data["iter"] = it
        data["infos"] = {**infos, "wall_s": wall_before + time.perf_counter() - t_start,  # over all chunks
                         "env_state": env.curriculum_state()}  # fmt: skip
        if auto is not None:
            data["infos"]["auto_schedule"] = auto.state()
        if world == 1:  # a resume then goes on as if never stopped (each rank of a distributed run restarts)
            data["infos"].update(episodes=env.episode_state(), episode_return=cur_return.cpu(),
                                 torch_rng=rng_state(env.device))
        buf = io.BytesIO()
        torch.save(data, buf)
        return atomic_write_bytes(run_dir / f"model_{it}.pt", buf.getvalue())

    phase_index = -1

    def enter_phase(it: int):
        """Apply the schedule's phase for iteration ``it`` if it changed (outside the rollout)."""
        nonlocal phase_index, obs
        index, phase = schedule.phase_at(it)
        if index == phase_index:
            return
        phase_index = index
        if phase.learning_rate is not None:
            alg.learning_rate = phase.learning_rate
            for group in alg.optimizer.param_groups:
                group["lr"] = phase.learning_rate
        env.apply_phase(terrain_shares=phase.terrain_shares, level_cap=phase.level_cap,
                        task_overrides=schedule.task_overrides(phase), init_level_max=phase.init_level_max,
                        level_seed=index)  # fmt: skip
        obs = env.get_observations()
        fresh = "" if phase.init_level_max is None else f", levels redrawn U{{0..{phase.init_level_max}}}"
        echo(f"phase {phase.name}: from iteration {it}, lr {alg.learning_rate:g}, cap {phase.level_cap}, "
             f"shares {phase.terrain_shares}{fresh}")  # fmt: skip

    def at_phase_start(it: int) -> bool:
        return it > 0 and schedule.phase_at(it)[0] != schedule.phase_at(it - 1)[0]

    if schedule is not None:
        enter_phase(start_it)  # the phase's layout first, so restored levels land on their terrain types
    env_state = (resume_ckpt or {}).get("infos", {}).get("env_state")
    if env_state is not None:  # the curriculum goes on where it stopped, not from the start levels
        # (but a phase that draws fresh levels keeps them when the resume is at its first iteration)
        phase = schedule.phase_at(start_it)[1] if schedule is not None else None
        fresh = phase is not None and phase.init_level_max is not None and at_phase_start(start_it)
        env.restore_curriculum(env_state, with_levels=not fresh)
        echo(f"curriculum restored: mean terrain level {float(env.t_terrain_level.float().mean()):.2f}")
    elif resume_ckpt is not None:
        echo("the checkpoint keeps no curriculum state (saved before session 7): levels start afresh")
    cur_return = torch.zeros(env.num_envs, device=env.device)
    resumed = (resume_ckpt or {}).get("infos", {})
    if "episodes" in resumed and world == 1:
        if schedule is not None and at_phase_start(start_it):
            echo(f"iteration {start_it} starts a phase: every env starts afresh, as without a stop")
        else:  # every env goes on with its episode, none re-spawned, as if the run had never stopped
            env.restore_episodes(resumed["episodes"])
            cur_return.copy_(resumed["episode_return"])
            if auto is not None:  # no new start, so no new warm-up
                auto.keep_warm(resumed["auto_schedule"])
            echo("episodes restored: every env goes on where it stopped")
    elif resume_ckpt is not None:
        echo("the checkpoint keeps no episodes (saved before session 52, or distributed): every env starts afresh")
    if "torch_rng" in resumed and world == 1:
        set_rng_state(resumed["torch_rng"], env.device)
    obs = env.get_observations()
    # distillation: per task, the mean squared gap between the student's (sampled) action and its
    # teacher's, over the rollout, to see on which terrain the student imitates worst
    imitation = torch.zeros((2, len(env.task_names)), device=env.device) if distill_from else None
    ones = torch.ones(env.num_envs, device=env.device) if distill_from else None  # the per-task counts' addend
    finished_return = torch.zeros((), device=env.device)
    finished = torch.zeros((), device=env.device)
    last_saved, it, checkpoint = start_it - 1, start_it - 1, latest_checkpoint(run_dir)
    progress = (run_dir / "progress.jsonl").open("a")
    signal_scope = contextlib.ExitStack()  # the handlers stay in place until the final save is done
    stop_signals = signal_scope.enter_context(stop_requests(echo))
    interrupted = finishing = False
    t_loop = time.perf_counter()  # the chunk's pace, set-up excluded (out_of_time)
    try:
        for it in range(start_it, max_iterations):
            if schedule is not None:
                enter_phase(it)
            weights = anneal_weights(cfg_task, it, max_iterations)
            if weights is not None:
                env.set_task_weights({cfg_task.name: weights})
            t0 = time.perf_counter()
            with torch.inference_mode():
                for _ in range(cfg["num_steps_per_env"]):
                    actions = alg.act(obs)
                    if imitation is not None:
                        gap = (alg.transition.actions - alg.transition.privileged_actions).square().mean(-1)
                        slot = env.t_task_slot.long()
                        imitation[0].index_add_(0, slot, gap)
                        imitation[1].index_add_(0, slot, ones)
                    obs, rewards, dones, extras = env.step(actions)
                    alg.process_env_step(obs, rewards, dones, extras)
                    cur_return += rewards
                    done_f = dones.float()
                    finished_return += (cur_return * done_f).sum()
                    finished += done_f.sum()
                    cur_return *= 1.0 - done_f
                alg.compute_returns(obs)
            t1 = time.perf_counter()
            losses = alg.update()
            t2 = time.perf_counter()
            log = extras.get("log") or env.pop_log()
            n_done = float(finished)
            mean_return = float(finished_return) / n_done if n_done else float("nan")
            finished_return.zero_()
            finished.zero_()
            sps = steps_per_it / (t2 - t0)
            row = {"iteration": it, "mean_reward": mean_return, "steps_per_s": sps, "collect_s": t1 - t0,
                   "success_rate": log.get("Episode/success_rate"),
                   "learn_s": t2 - t1, "learning_rate": alg.learning_rate,
                   "action_std": float(alg.get_policy().output_std.detach().mean()),
                   "mean_episode_length": log.get("Episode/length_s", float("nan")) / env.dt,
                   "terrain_level": log.get("Curriculum/terrain_level"),
                   "played_level": log.get("Curriculum/played_level"),
                   "diverged": log.get("Episode/diverged", 0.0),
                   **{f"loss/{k}": v for k, v in losses.items()}}  # fmt: skip
            if imitation is not None:
                sums, counts = imitation.tolist()  # one host sync
                row.update({f"imitation/{name}": g / n for name, g, n in zip(env.task_names, sums, counts) if n > 0})
                imitation.zero_()
            for key, value in log.items():
                if key.startswith("Task/") and key.endswith("/failure_rate"):
                    row[f"fr/{key.split('/')[1]}"] = value
                if key.startswith("Task/") and key.endswith("/success_rate"):
                    row[f"sr/{key.split('/')[1]}"] = value
                if key.startswith("Task/") and key.endswith("/latest_success_rate"):
                    row[f"sr_latest/{key.split('/')[1]}"] = value
                if key.startswith("Task/") and key.endswith("/sampling_share"):
                    row[f"share/{key.split('/')[1]}"] = value
            if auto is not None:
                shares, caps = auto.update(log)
                env.set_sampling(shares, caps)
                row.update({f"auto/share/{k}": v for k, v in shares.items()})
                row.update({f"auto/cap/{k}": v for k, v in caps.items()})
            for key, value in {**{k: v for k, v in row.items() if k != "iteration"}, **log}.items():
                if value is not None and np.isfinite(value):
                    writer.add_scalar(key if "/" in key else f"Train/{key}", value, it)
            progress.write(json.dumps(row) + "\n")
            progress.flush()
            echo(f"it {it:5d}/{max_iterations}  reward {mean_return:8.3f}  ep_len {row['mean_episode_length']:6.1f}  "
                 f"level {row['terrain_level'] or 0:4.2f}  fail {log.get('Episode/failure_rate', float('nan')):.3f}  "
                 f"diverged {row['diverged']:.0f}  "
                 f"{sps:9,.0f} steps/s  (collect {t1 - t0:.2f} s, learn {t2 - t1:.2f} s)")  # fmt: skip
            if (it + 1) % save_interval == 0 or it == max_iterations - 1:
                checkpoint, last_saved = save(it), it
            stop = None
            now, left = time.perf_counter(), max_iterations - 1 - it
            if out_of_time(time_limit_s, now - t_start, now - t_loop, it + 1 - start_it, left):
                stop = f"time limit {time_limit_s:.0f} s reached"
            elif stop_signals:
                stop = f"stopped by {stop_signals[0]}"
            elif time_limit_s is not None and now - t_start > time_limit_s and not finishing:  # past it, in grace
                finishing = True
                echo(f"time limit {time_limit_s:.0f} s reached {left} iterations before the end: finishing the run")
            if distributed and any_rank(stop is not None, env.device):  # every rank stops where any does
                stop = stop or "stopped with another rank"
            if stop:
                echo(f"{stop} after iteration {it}")
                break
    except KeyboardInterrupt:
        echo("interrupted: saving the last completed iteration")
        it -= 1  # the iteration in progress did not finish
        interrupted = True  # stopped at once: the ranks' collectives may no longer match (no barrier below)
    finally:
        signal_scope.close()
        if it >= start_it and last_saved != it:
            checkpoint = save(it)
        progress.close()
        writer.close()
    wall = time.perf_counter() - t_start
    env_steps = (it + 1 - start_it) * steps_per_it
    if it >= start_it:
        append_chunk(run_dir, {"first_iteration": start_it, "last_iteration": it, "env_steps": env_steps,
                               "wall_s": wall, "device": env.device, "gpu": meta["gpu"], "git_sha": meta["git_sha"],
                               "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                               "note": note})  # fmt: skip
    env.close()  # a script that trains and then evaluates in one process gets the memory back
    if distributed and not interrupted:  # no rank returns before rank 0 wrote the run folder (a resume may read it)
        torch.distributed.barrier()
    return TrainResult(run_dir, it, checkpoint, env_steps, wall)

