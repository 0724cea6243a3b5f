"""Play a policy: record a rollout, preview it as a GIF, export the actor (ONNX, TorchScript).

``rollout`` runs the deterministic actor (the action mean) on a task without observation noise and
records env 0's body poses every policy step; ``write_preview_gif`` draws them as a stick figure
without a display (matplotlib Agg + Pillow); ``export_onnx`` / ``export_jit`` write the actor for
deployment (input ``obs`` (B, obs_dim), output ``actions`` (B, 12), normaliser included).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from newton_go2.scenes import go2
from newton_go2.util import atomic_path

POLICY_DT = 0.02  # [s] one policy step (4 physics steps of 0.005 s)
ONNX_HINT = "ONNX export needs the onnx and onnxscript packages: pip install onnx onnxscript"


def _as_policy(checkpoint_or_policy, device: str):
    from newton_go2.train.policy import Policy, load_policy

    if isinstance(checkpoint_or_policy, Policy):
        return checkpoint_or_policy
    return load_policy(checkpoint_or_policy, device=device)


def _num_rows(task, env_kwargs: dict) -> int:
    from newton_go2.scenes.terrain import TerrainCfg

    if task.terrain_types == ("plane",):
        return 1
    return int((env_kwargs.get("terrain") or {}).get("num_rows", TerrainCfg.num_rows))


def rollout(checkpoint_or_policy, task: str | None = None, steps: int = 250, device: str = "cpu", seed: int = 0,
            level: int | None = None, env_kwargs: dict | None = None, *, num_envs: int = 1,
            progress: bool = False) -> dict:  # fmt: skip
    """Run the deterministic policy for ``steps`` policy steps and record env 0.

    Args:
        checkpoint_or_policy: a ``Policy`` or a checkpoint path (``model_<it>.pt`` or a run folder).
        task: task name (default: the task the policy was trained on).
        level: terrain level to play (frozen curriculum); None = the task's initial levels.
        env_kwargs: extra ``Go2Env`` keyword arguments (e.g. ``{"terrain": {"num_cols": 4}}``);
            ``obs_noise`` defaults to False here.
        num_envs: worlds simulated (only env 0 is recorded).
        progress: show a tqdm bar over the steps (stderr).

    Returns a dict of numpy arrays (T = steps + 1 frames: frame 0 is the spawn, frame k the state
    after step k; an env that ended an episode in step k shows its re-spawn at frame k):
    ``body_q`` (T, 13, 7) world pose of every body of env 0 [x y z qx qy qz qw] (``go2.BODY_NAMES``),
    ``base_pos`` (T, 3), ``time`` (T,) [s]; per step (``steps`` rows): ``commands`` (steps, 3) the
    command (vx, vy, wz) each step tracked, ``rewards`` (steps,), ``dones`` (steps,) bool; and
    ``dt`` (s per frame), ``fps``, ``task``, ``level``, ``terrain`` (the env's ``Terrain``, None on
    the plane) for ``write_rollout_usd``.
    """
    from newton_go2 import tasks as T
    from newton_go2.env.go2_env import Go2Env
    from newton_go2.evaluate.evaluator import env_task_cfg
    from newton_go2.evaluate.metrics import EVAL_TASKS
    from newton_go2.kernels.terms import obs_dim

    if isinstance(steps, bool) or int(steps) != steps or steps < 1:
        raise ValueError(f"steps={steps!r}: must be an integer >= 1")
    steps = int(steps)
    policy = _as_policy(checkpoint_or_policy, device)
    task = task or policy.task
    if task not in T.TASKS:
        raise ValueError(f"unknown task {task!r}; allowed: {', '.join(T.TASKS)}")
    if task in EVAL_TASKS:  # as `eval` builds it: a conditioned policy is told the task's terrain
        cfg = env_task_cfg(policy.obs_dim, task)
    else:  # a training mix (MTL): its own observation size
        cfg = T.load_task(task)
        if obs_dim(cfg.conditioned) != policy.obs_dim:  # checked before building the env (terrain takes a while)
            raise ValueError(f"the policy takes {policy.obs_dim} observations but task {task} gives "
                             f"{obs_dim(cfg.conditioned)} (trained on {policy.task})")  # fmt: skip
    if getattr(policy, "history_len", 0):  # a terrain classifier reads the proprioceptive history group
        cfg = dataclasses.replace(cfg, history_len=policy.history_len)
    env_kwargs = {"obs_noise": False, **(env_kwargs or {})}
    if level is not None:
        rows = _num_rows(cfg, env_kwargs)
        if isinstance(level, bool) or int(level) != level or not 0 <= level < rows:
            raise ValueError(f"level={level!r}: must be an integer in 0..{rows - 1} for task {task}")
        env_kwargs["levels"] = [int(level)]

    torch.manual_seed(seed)
    env = Go2Env(cfg, num_envs, device, seed, **env_kwargs)
    nb = len(go2.BODY_NAMES)
    if env.sim.bodies_per_world != nb:  # pragma: no cover - guards the body_q reshape
        raise RuntimeError(f"expected {nb} bodies per world, the model has {env.sim.bodies_per_world}")

    def body_q_env0() -> np.ndarray:  # one host copy per step
        return env.sim.state.body_q.numpy().reshape(env.num_envs, nb, 7)[0].copy()

    body_q = np.empty((steps + 1, nb, 7), np.float32)
    commands = np.empty((steps, 3), np.float32)
    rewards = np.empty(steps, np.float32)
    dones = np.empty(steps, bool)
    body_q[0] = body_q_env0()
    obs = env.get_observations()
    terrain = getattr(env, "terrain", None)
    terrain = terrain if hasattr(terrain, "heights") else None  # the plane's stand-in is not a Terrain
    dt = env.dt
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=f"play {task}", unit="step", leave=False)
    try:
        for k in range(steps):
            actions = policy(obs)  # every group: an inferring actor also reads "history"
            obs, rew, done, _ = env.step(actions)
            body_q[k + 1] = body_q_env0()
            commands[k] = env.t_step_commands[0].cpu().numpy()
            rewards[k] = float(rew[0])
            dones[k] = bool(done[0])
            if bar is not None:
                bar.update(1)
    finally:  # the env's memory comes back whether the rollout ends or fails
        if bar is not None:
            bar.close()
        env.close()
    return {
        "body_q": body_q, "base_pos": body_q[:, 0, :3].copy(), "time": np.arange(steps + 1) * dt,
        "commands": commands, "rewards": rewards, "dones": dones, "dt": dt, "fps": 1.0 / dt,
        "task": task, "level": level, "terrain": terrain,
    }  # fmt: skip


# --- preview ---------------------------------------------------------------------------------------
def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v (..., 3) by unit quaternions q (..., 4) [qx qy qz qw]."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


_BOX_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def skeleton(body_q: np.ndarray) -> dict:
    """Stick-figure points of every frame of ``body_q`` (T, 13, 7): ``box`` (T, 8, 3) trunk corners,
    ``legs`` (T, 4, 4, 3) hip, thigh, calf origins and foot per leg (``go2.LEGS``), ``head`` (T, 3)."""
    body_q = np.asarray(body_q, np.float64)
    index = {n: i for i, n in enumerate(go2.BODY_NAMES)}
    base = body_q[:, index["base"]]
    _, _, pos, half, _ = go2.COLLIDERS["base"][0]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    corners = np.asarray(pos) + signs * np.asarray(half)  # (8, 3) in the base frame
    box = base[:, None, :3] + _rotate(base[:, None, 3:], corners[None])
    head_pos = next(c[2] for c in go2.COLLIDERS["base"] if c[1] == "head")
    head = base[:, :3] + _rotate(base[:, 3:], np.asarray(head_pos, np.float64)[None])
    legs = []
    for leg in go2.LEGS:
        hip, thigh, calf = (body_q[:, index[f"{leg}_{p}"]] for p in ("hip", "thigh", "calf"))
        foot = calf[:, :3] + _rotate(calf[:, 3:], np.asarray(go2.FOOT_OFFSET, np.float64)[None])
        legs.append(np.stack([hip[:, :3], thigh[:, :3], calf[:, :3], foot], axis=1))
    return {"box": box, "legs": np.stack(legs, axis=1), "head": head}


def write_preview_gif(body_q: np.ndarray, path: str | Path, fps: float = 25, stride: int = 2, *,
                      dt: float = POLICY_DT, title: str = "", terrain=None, commands=None,
                      view: float = 0.7, dpi: int = 80) -> Path:  # fmt: skip
    """Animate ``body_q`` (T, 13, 7) as a 3D stick figure and save it as a GIF (Pillow), atomically,
    without a display (an Agg canvas; pyplot and its backend are left alone).

    Every ``stride``-th frame is drawn (at ``fps`` frames per second; 25 with stride 2 is real time
    for 50 Hz data); ``dt`` is the time between frames of ``body_q``. The camera follows the base
    (a ``view``-metre half-width cube around it) over a ground grid (the ``Terrain``'s heights when
    given, pits drawn 0.15 m deep). ``commands`` (T - 1 or T, 3) adds the command to the title.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from newton_go2.scenes.rollout_usd import check_body_q

    body_q = check_body_q(body_q)
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path={str(path)!r}: must end in .gif")
    if isinstance(stride, bool) or int(stride) != stride or stride < 1:
        raise ValueError(f"stride={stride!r}: must be an integer >= 1")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r}: must be > 0")
    frames = list(range(0, body_q.shape[0], int(stride)))
    sk = skeleton(body_q)
    base = body_q[:, 0, :3]
    has_terrain = terrain is not None and hasattr(terrain, "height_at")

    fig = Figure(figsize=(5.0, 4.0), dpi=dpi)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.88)
    ax = fig.add_subplot(projection="3d")
    ax.view_init(elev=22.0, azim=-60.0)
    z_span = 0.6  # [m] shown above the ground under the base
    ax.set_box_aspect((2 * view, 2 * view, z_span), zoom=1.4)
    ax.set_axis_off()  # the ground grid below is the only reference (and drawing ticks is slow)
    box_lines = [ax.plot([], [], [], color="0.15", lw=1.5)[0] for _ in _BOX_EDGES]
    leg_colors = ("tab:red", "tab:blue", "tab:orange", "tab:cyan")
    leg_lines = [ax.plot([], [], [], color=c, lw=2.5, marker="o", ms=2.5)[0] for c in leg_colors]
    head_pt = ax.plot([], [], [], color="tab:orange", marker="o", ms=6, ls="")[0]
    shadow = ax.plot([], [], [], color="0.6", marker="o", ms=3, ls="")[0]
    spacing, n_lines = 0.2, int(math.ceil(2 * view / 0.2)) + 2
    grid_x = [ax.plot([], [], [], color="0.75", lw=0.6)[0] for _ in range(n_lines)]
    grid_y = [ax.plot([], [], [], color="0.75", lw=0.6)[0] for _ in range(n_lines)]
    label = ax.set_title("", fontsize=9)

    surface = None
    if has_terrain and hasattr(terrain, "heights"):
        from newton_go2.scenes.rollout_usd import crop_terrain

        surface = crop_terrain(terrain, base[:, :2].min(0), base[:, :2].max(0), size=2 * view + 1.0, margin=view + 0.5)
        if surface.pit.any():  # draw pits 0.15 m down rather than pit_depth (keeps the view on the robot)
            depth = float(getattr(getattr(terrain, "cfg", None), "pit_depth", 0.0))
            surface = dataclasses.replace(surface, heights=surface.heights + (depth - 0.15) * surface.pit)
    elif has_terrain:
        surface = terrain

    def ground(x, y):
        if surface is None:
            return np.zeros(np.broadcast(x, y).shape)
        return np.asarray(surface.height_at(x, y), np.float64)

    def draw(i):
        k = frames[i]
        cx, cy, _ = base[k]
        g0 = float(ground(cx, cy))
        ax.set_xlim(cx - view, cx + view)
        ax.set_ylim(cy - view, cy + view)
        ax.set_zlim(g0 - 0.05, g0 - 0.05 + z_span)
        x0, y0 = math.floor((cx - view) / spacing) * spacing, math.floor((cy - view) / spacing) * spacing
        s = np.linspace(0.0, 2 * view + spacing, 24)
        for j, (lx, ly) in enumerate(zip(grid_x, grid_y)):
            xs, ys = np.full_like(s, x0 + j * spacing), y0 + s
            lx.set_data_3d(xs, ys, ground(xs, ys))
            xs, ys = x0 + s, np.full_like(s, y0 + j * spacing)
            ly.set_data_3d(xs, ys, ground(xs, ys))
        box = sk["box"][k]
        for line, (a, b) in zip(box_lines, _BOX_EDGES):
            line.set_data_3d(box[[a, b], 0], box[[a, b], 1], box[[a, b], 2])
        feet = sk["legs"][k, :, 3]
        for line, pts in zip(leg_lines, sk["legs"][k]):
            line.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])
        head_pt.set_data_3d([sk["head"][k, 0]], [sk["head"][k, 1]], [sk["head"][k, 2]])
        shadow.set_data_3d(feet[:, 0], feet[:, 1], ground(feet[:, 0], feet[:, 1]))
        text = f"{title}  t = {k * dt:5.2f} s" if title else f"t = {k * dt:5.2f} s"
        if commands is not None and len(commands):
            c = np.asarray(commands)[min(max(k - 1, 0), len(commands) - 1)]
            text += f"\ncmd vx {c[0]:+.2f} vy {c[1]:+.2f} wz {c[2]:+.2f}"
        label.set_text(text)
        return []

    anim = FuncAnimation(fig, draw, frames=len(frames), interval=1000.0 / fps, blit=False)
    with atomic_path(path) as tmp:
        anim.save(tmp, writer=PillowWriter(fps=fps))
    return path


# --- export ----------------------------------------------------------------------------------------
def _actor(policy):
    actor = getattr(policy, "actor", policy)
    if not hasattr(actor, "as_onnx") or not hasattr(actor, "as_jit"):
        raise TypeError(f"cannot export {type(actor).__name__}: expected an rsl-rl MLPModel actor (a Policy)")
    return actor


def onnx_missing() -> str | None:
    """None when ONNX export can run here, else the one-line hint (``pip install onnx onnxscript``)."""
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError:
        return ONNX_HINT
    return None


def export_onnx(policy, path: str | Path, verbose: bool = False) -> Path:
    """Write the actor as ONNX (opset 18, one self-contained file): input ``obs`` (batch, obs_dim; a
    terrain-inferring actor's: obs_dim + history_dim, the ``history`` group after the observation),
    output ``actions`` (batch, 12), the batch dimension dynamic. Uses rsl-rl's ``as_onnx`` module
    like ``OnPolicyRunner.export_policy_to_onnx``. Raises RuntimeError with the install hint when
    ``onnx``/``onnxscript`` are missing."""
    import inspect

    hint = onnx_missing()
    if hint:
        raise RuntimeError(hint)
    path = Path(path)
    as_onnx = _actor(policy).as_onnx  # rsl-rl 5.5.2 dropped its ``verbose`` argument
    model = as_onnx(verbose=verbose) if "verbose" in inspect.signature(as_onnx).parameters else as_onnx()
    model = model.to("cpu").eval()
    kwargs = dict(export_params=True, opset_version=18, verbose=verbose, input_names=model.input_names,
                  output_names=model.output_names)  # fmt: skip
    params = inspect.signature(torch.onnx.export).parameters
    if "dynamic_shapes" in params and "external_data" in params:  # torch >= 2.6: the dynamo exporter
        kwargs.update(dynamic_shapes=({0: torch.export.Dim("batch")},), external_data=False)
    else:  # pragma: no cover - older torch: the TorchScript exporter
        kwargs.update(dynamic_axes={model.input_names[0]: {0: "batch"}, model.output_names[0]: {0: "batch"}})
    onnx_logger = logging.getLogger("torch.onnx")
    level = onnx_logger.level
    try:
        with contextlib.ExitStack() as stack, atomic_path(path) as tmp:
            stack.enter_context(warnings.catch_warnings())
            warnings.simplefilter("ignore")
            if not verbose:  # the dynamo exporter prints its progress
                stack.enter_context(contextlib.redirect_stdout(stack.enter_context(open(os.devnull, "w"))))
            onnx_logger.setLevel(logging.ERROR if not verbose else level)
            torch.onnx.export(model, model.get_dummy_inputs(), tmp, **kwargs)
    finally:
        onnx_logger.setLevel(level)
    return path


def export_jit(policy, path: str | Path) -> Path:
    """Write the actor as TorchScript (no extra packages): ``torch.jit.load(path)(obs) -> actions``,
    obs (batch, obs_dim) float32 on CPU (a terrain-inferring actor: the policy observation and then
    its ``history`` group, (batch, obs_dim + history_dim)). Scripted from rsl-rl's ``as_jit`` module (traced if
    scripting fails)."""
    path = Path(path)
    model = _actor(policy).as_jit().to("cpu").eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchScript's deprecation notice
        try:
            scripted = torch.jit.script(model)
        except Exception:  # pragma: no cover - a module TorchScript cannot compile
            obs_dim = getattr(model, "input_size", _actor(policy).obs_dim)
            scripted = torch.jit.trace(model, torch.zeros(1, obs_dim))
        with atomic_path(path) as tmp:
            scripted.save(tmp)
    return path
