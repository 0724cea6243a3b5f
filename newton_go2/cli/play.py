"""``newton-go2 play``: run a policy on a task, write the rollout as USD + a GIF preview, export the actor."""

from __future__ import annotations

import json
from pathlib import Path

import click

from newton_go2.cli.common import DEVICE, OutputPath
from newton_go2.cli.train import TASK

EXPORTS = {"onnx": "policy.onnx", "jit": "policy.pt"}


@click.command("play")
@click.option("--checkpoint", type=click.Path(exists=True), required=True,
              help="A model_<it>.pt checkpoint or a run folder (its latest checkpoint).")  # fmt: skip
@click.option("--task", type=TASK, default=None, help="Task to play (default: the one the policy was trained on).")
@click.option("--steps", type=click.IntRange(min=1), default=250, show_default=True,
              help="Policy steps (50 per second).")  # fmt: skip
@click.option("--device", type=DEVICE, default="cpu", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Terrain, spawn and command seed.")
@click.option("--level", type=click.IntRange(min=0), default=None,
              help="Terrain level to play (0 = easiest; default: the task's initial levels).")  # fmt: skip
@click.option("--out", type=OutputPath(file_okay=False), default="play", show_default=True,
              help="Output folder: rollout.usda, rollout.gif, policy.onnx / policy.pt.")  # fmt: skip
@click.option("--gif/--no-gif", default=True, show_default=True, help="Render the GIF preview (no display needed).")
@click.option("--export", "export", type=click.Choice(sorted(EXPORTS)), default=None,
              help="Also write the actor: onnx (needs: pip install onnx onnxscript) or jit (TorchScript); "
                   "input obs (batch, 235 or 239), for a terrain-inferring actor (MTL-infer*) the observation "
                   "then its proprioceptive history (batch, 460).")
@click.option("--quiet", is_flag=True, help="No progress bar, only errors.")
@click.option("--json", "as_json", is_flag=True, help="Print the written files and a rollout summary as JSON.")
def play(checkpoint, task, steps, device, seed, level, out, gif, export, quiet, as_json):
    """Play a trained policy on a task: the rollout as time-sampled USD (robot and terrain, opens in
    any USD viewer, e.g. usdview), a GIF preview and optionally the actor as ONNX or TorchScript.

    Only the first env is simulated and recorded.

    \b
    Examples:
      newton-go2 play --checkpoint logs/A1/run_s0 --task A1 --out play/A1
      newton-go2 play --checkpoint logs/B2/run_s0/model_1499.pt --level 5 --steps 500 --out play/B2
      newton-go2 play --checkpoint logs/MTL/run_s0 --task C2 --level 3 --no-gif --export onnx
      usdview play/A1/rollout.usda
    """
    import numpy as np

    from newton_go2.evaluate.play import (
        export_jit,
        export_onnx,
        onnx_missing,
        rollout,
        write_preview_gif,
    )
    from newton_go2.scenes.rollout_usd import write_rollout_usd
    from newton_go2.train.policy import load_policy

    if export == "onnx" and (hint := onnx_missing()):
        raise click.UsageError(hint)  # before the rollout, not after it
    quiet = quiet or as_json
    echo = (lambda *a, **k: None) if quiet else click.echo
    try:
        policy = load_policy(checkpoint, device=device)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    try:
        task = task or policy.task
        result = rollout(policy, task, steps=steps, device=device, seed=seed, level=level, progress=not quiet)
    except (ValueError, KeyError) as e:
        raise click.UsageError(str(e).strip("'\"")) from None
    out = Path(out)
    written = [write_rollout_usd(out / "rollout.usda", result["body_q"], result["fps"], result["terrain"])]
    if gif:
        level_text = f" level {level}" if level is not None else ""
        written.append(write_preview_gif(result["body_q"], out / "rollout.gif", fps=25, stride=2, dt=result["dt"],
                                         title=f"{task}{level_text}", terrain=result["terrain"],
                                         commands=result["commands"]))  # fmt: skip
    if export:
        try:
            writer = export_onnx if export == "onnx" else export_jit
            written.append(writer(policy, out / EXPORTS[export]))
        except RuntimeError as e:
            raise click.ClickException(str(e)) from None
    hops = np.linalg.norm(np.diff(result["base_pos"][:, :2], axis=0), axis=1)
    walked = float(hops[~result["dones"]].sum())  # re-spawns are not walking
    echo(f"{task}: {steps} steps ({steps * result['dt']:.1f} s), {int(result['dones'].sum())} episode end(s), "
         f"mean reward {float(result['rewards'].mean()):.4f}, base walked {walked:.2f} m")  # fmt: skip
    for path in written:
        echo(f"wrote {path}")
    if as_json:
        click.echo(json.dumps({"task": task, "steps": steps, "episode_ends": int(result["dones"].sum()),
                               "mean_reward": float(result["rewards"].mean()), "base_walked_m": walked,
                               "files": [str(p) for p in written]}, indent=2))  # fmt: skip
