"""``newton-go2 eval``: seeded, unbiased (K episodes per env), levels spread, honest failures, files.

CPU only and short: tasks on the infinite plane (A1, A2; C2 on a one-column terrain for the
level test), 4 envs, 8 episodes, episodes shortened to 0.4 s (20 policy steps) through
``task_cfg_overrides`` (recorded in the result; not protocol numbers).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from tensordict import TensorDict

from newton_go2.cli.eval import eval_cmd
from newton_go2.evaluate import evaluator as E
from newton_go2.evaluate.aggregate import load_results
from newton_go2.evaluate.metrics import summarize

SHORT = {"episode_length_s": 0.4}  # 20 policy steps
STEPS = 20
SMALL = dict(episodes=8, num_envs=4, task_cfg_overrides=SHORT)


def _dump(obj) -> str:
    return json.dumps(obj, sort_keys=True)


def make_checkpoint(path: Path, obs_dim: int, *, task="A1", seed=0, conditioned=False, constant=None) -> Path:
    """A checkpoint in train()'s format with a fresh actor; ``constant`` makes it output that action."""
    from rsl_rl.models import MLPModel

    from newton_go2.tasks import load_task
    from newton_go2.train.config import ppo_cfg

    torch.manual_seed(0)
    cfg = dict(ppo_cfg(load_task(task))["actor"])
    cfg.pop("class_name")
    dummy = TensorDict({"policy": torch.zeros(1, obs_dim)}, batch_size=[1])
    actor = MLPModel(dummy, {"actor": ["policy"]}, "actor", 12, **cfg)
    if constant is not None:
        last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.fill_(constant)
    infos = {"task": task, "seed": seed, "num_envs": 4, "obs_dim": obs_dim, "conditioned": conditioned}
    torch.save({"actor_state_dict": actor.state_dict(), "critic_state_dict": {}, "optimizer_state_dict": {},
                "iter": 0, "infos": infos}, path)  # fmt: skip
    return path


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    """A real 1-iteration A1 checkpoint from train(), plus hand-made ones of the same format."""
    from newton_go2.train.run import train

    root = tmp_path_factory.mktemp("eval_ckpts")
    run = train("A1", 4, 1, device="cpu", log_root=root / "logs", run_name="r_s0", echo=lambda *a: None)
    return {
        "a1": Path(run.checkpoint),
        # +100 on every joint (clamped by the env) folds the legs: base contact within ~15 steps
        "fall": make_checkpoint(root / "fall.pt", 235, task="A2", seed=3, constant=100.0),
        "mtl": make_checkpoint(root / "mtl.pt", 239, task="MTL", seed=1, conditioned=True),
        "bad": make_checkpoint(root / "bad.pt", 100, task="A1"),
    }


@pytest.fixture(scope="module")
def a1_result(ckpts):
    return E.evaluate(ckpts["a1"], "A1", seed=0, **SMALL)


# (a) seeded ----------------------------------------------------------------------------------
def test_same_seed_gives_identical_json(ckpts, a1_result, tmp_path):
    again = E.evaluate(ckpts["a1"], "A1", seed=0, **SMALL)
    assert _dump(again) == _dump(a1_result)
    assert _dump(again["summary"]) == _dump(a1_result["summary"])
    a = E.write_results([a1_result], tmp_path / "a")[0].read_bytes()
    b = E.write_results([again], tmp_path / "b")[0].read_bytes()
    assert a == b
    other = E.evaluate(ckpts["a1"], "A1", seed=1, **SMALL)
    assert other["eval_seed"] == 1 and other["episodes"]["lin_err"] != a1_result["episodes"]["lin_err"]


def test_result_records_the_setup(ckpts, a1_result):
    r = a1_result
    assert (r["policy"], r["seed"], r["task"], r["iteration"]) == ("A1", 0, "A1", 0)
    assert r["checkpoint"] == str(ckpts["a1"]) and r["eval_seed"] == 0
    assert (r["num_envs"], r["episodes_per_env"], r["episodes_requested"]) == (4, 2, 8)
    assert r["obs_noise"] is False and r["device"] == "cpu" and r["conditioned"] is False
    assert r["task_cfg_overrides"] == SHORT and r["max_episode_length"] == STEPS
    assert r["summary"]["n_episodes"] == 8 and 0.0 <= r["summary"]["SR"] <= 1.0
    assert "terrain_inference" not in r and "terrain_accuracy" not in r["summary"]  # an MLP infers no terrain
    # the stored table keeps 6 significant digits; the summary came from the full-precision one
    assert all(float(f"{v:.6g}") == v for v in r["episodes"]["lin_err"] + r["episodes"]["step_ratio"])
    assert summarize(r["episodes"])["mean_lin_err"] == pytest.approx(r["summary"]["mean_lin_err"], rel=1e-5)
    # a barely trained policy stands for 0.4 s: every episode is a time-out of exactly 20 steps,
    # scored up to and including its last step, and a time-out is not a failure
    assert r["episodes"]["steps"] == [STEPS] * 8
    assert not any(r["episodes"]["failed"]) and r["summary"]["FR"] == 0.0


# (b) every env contributes exactly K episodes ----------------------------------------------
def test_every_env_contributes_k_episodes(ckpts, a1_result):
    assert Counter(a1_result["episodes"]["env"]) == {0: 2, 1: 2, 2: 2, 3: 2}
    # envs that fail at different times still give exactly K each (no bias towards failing envs);
    # K = ceil(10 / 4) = 3
    r = E.evaluate(ckpts["fall"], "A2", episodes=10, num_envs=4, task_cfg_overrides=SHORT)
    assert r["episodes_per_env"] == 3 and r["summary"]["n_episodes"] == 12
    assert Counter(r["episodes"]["env"]) == {0: 3, 1: 3, 2: 3, 3: 3}
    pairs = Counter(zip(r["episodes"]["env"], r["episodes"]["episode"]))
    assert pairs == {(e, k): 1 for e in range(4) for k in range(3)}


# (c) levels spread evenly, curriculum frozen -------------------------------------------------
def test_levels_per_env_spreads_evenly():
    assert E.levels_per_env(10) == list(range(10))
    counts = Counter(E.levels_per_env(1024))
    assert sorted(counts) == list(range(10)) and max(counts.values()) - min(counts.values()) <= 1
    assert E.levels_per_env(7, [0, 5, 9]) == [0, 5, 9, 0, 5, 9, 0]
    with pytest.raises(ValueError, match="0..9"):
        E.levels_per_env(4, [0, 10])


def test_levels_on_a_terrain_grid(ckpts):
    # C2 on a 10 x 1 grid (small and fast): env i plays level i; failing envs would be demoted by
    # a live curriculum, evaluate() checks that levels did not move
    r = E.evaluate(ckpts["fall"], "C2", episodes=10, num_envs=10, task_cfg_overrides=SHORT,
                   env_kwargs={"terrain": {"num_cols": 1, "border": 2.0}})  # fmt: skip
    assert r["levels"] == list(range(10)) and r["env_levels"] == list(range(10)) and r["terrain_rows"] == 10
    assert Counter(r["episodes"]["level"]) == {lvl: 1 for lvl in range(10)}
    assert all(lvl == env for env, lvl in zip(r["episodes"]["env"], r["episodes"]["level"]))


def test_evaluate_frees_its_worlds(ckpts, monkeypatch):
    """The env an evaluation builds is gone when it returns, even if Python's cyclic collector never
    runs: Newton's model sits in reference cycles, and evaluations one after another (eval over
    several checkpoints and tasks, the demo) had piled up about 3 GB per 64-env C2 env on the CPU."""
    import gc
    import weakref

    from newton_go2.env.sim import Go2Sim

    models, build = [], Go2Sim.__init__

    def watched(self, *args, **kwargs):
        build(self, *args, **kwargs)
        models.append(weakref.ref(self.model))

    monkeypatch.setattr(Go2Sim, "__init__", watched)
    gc.collect()
    gc.disable()
    try:
        E.evaluate(ckpts["a1"], "A2", **SMALL)
        alive = [m() is not None for m in models]
    finally:
        gc.enable()
    assert alive == [False]


def test_given_levels_on_the_plane(ckpts):
    r = E.evaluate(ckpts["a1"], "A2", levels=[0, 5, 9], **SMALL)
    assert r["levels"] == [0, 5, 9]
    assert r["terrain_rows"] == 1 and r["env_levels"] == [0] * 4  # the plane has one level
    assert r["episodes"]["level"] == [0] * 8


# (d) observation sizes ------------------------------------------------------------------------
def test_obs_size_mismatch_is_refused(ckpts):
    with pytest.raises(ValueError, match=r"observation size 100 does not fit task A1.*235.*239"):
        E.evaluate(ckpts["bad"], "A1", **SMALL)
    with pytest.raises(ValueError, match="unknown evaluation task"):
        E.evaluate(ckpts["a1"], "MTL", **SMALL)


def test_conditioned_policy_gets_the_task_terrain(ckpts):
    r = E.evaluate(ckpts["mtl"], "A1", **SMALL)
    assert (r["policy"], r["seed"], r["obs_dim"], r["conditioned"], r["terrain"]) == ("MTL", 1, 239, True, "flat")
    assert r["summary"]["n_episodes"] == 8
    cfg = E.env_task_cfg(239, "C2")
    assert cfg.conditioned and cfg.name == "C2" and not E.env_task_cfg(235, "C2").conditioned
    assert E.env_task_cfg(235, "A1", {"episode_length_s": 1}).episode_length_s == 1.0  # int -> float


def test_held_out_tasks_are_their_base_task_on_a_terrain_no_policy_trains_on():
    """C1, H1-H3: the base task with only the name and the terrain changed (commands, spawn yaw,
    thresholds kept); a conditioned policy is told the base's terrain; the CLI offers the same names."""
    import dataclasses

    from newton_go2 import tasks as T
    from newton_go2.cli.eval import EVAL_TASKS as CLI_TASKS
    from newton_go2.evaluate.metrics import EVAL_TASKS, HELD_OUT_TASKS, THRESHOLDS
    from newton_go2.scenes.terrain import HELD_OUT_TYPES

    assert tuple(T.HELD_OUT_BASE) == HELD_OUT_TASKS and CLI_TASKS == EVAL_TASKS
    assert sorted(ty for _, ty in T.HELD_OUT_BASE.values()) == sorted(HELD_OUT_TYPES)
    for name, (base, terrain) in T.HELD_OUT_BASE.items():
        cfg, ref = T.load_task(name), T.load_task(base)
        assert dataclasses.replace(cfg, name=base, terrain_types=ref.terrain_types) == ref
        assert cfg.terrain_types == (terrain,) and THRESHOLDS[name] == THRESHOLDS[base]
        assert T.TERRAIN_OF_TASK[name] == T.TERRAIN_ID_OF_TYPE[terrain] == T.TERRAIN_OF_TASK[base]


def test_conditioned_policy_on_stepping_stones_is_told_gap(ckpts):
    # C1 on a 10 x 1 grid: the env builds the held-out terrain, gives every env the gap one-hot, and
    # the result names the terrain the policy was told
    r = E.evaluate(ckpts["mtl"], "C1", episodes=2, num_envs=2, task_cfg_overrides=SHORT, levels=[0, 9],
                   env_kwargs={"terrain": {"num_cols": 1, "border": 2.0}})  # fmt: skip
    assert (r["task"], r["conditioned"], r["terrain"], r["env_levels"]) == ("C1", True, "gap", [0, 9])
    assert r["thresholds"] == {"eps_lin": 0.45, "eps_ang": 0.75, "rho_min": 0.65} and r["summary"]["n_episodes"] == 2


# (f) failures -------------------------------------------------------------------------------
def test_base_contact_is_a_failure(ckpts):
    r = E.evaluate(ckpts["fall"], "A2", **SMALL)
    eps = r["episodes"]
    assert all(eps["failed"]) and not any(eps["success"])
    assert all(0 < t < STEPS for t in eps["steps"])  # ended by base contact before the time-out
    assert r["summary"]["FR"] == 1.0 and r["summary"]["outcomes"]["failed"] == 1.0


# (e) files and CLI --------------------------------------------------------------------------
def test_write_results_layout(a1_result, tmp_path):
    r2 = dict(a1_result, policy="MTL", seed=2, task="B1")
    paths = E.write_results([a1_result, r2], tmp_path)
    assert paths[0] == tmp_path / "A1_s0" / "A1.json" and paths[1] == tmp_path / "MTL_s2" / "B1.json"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [(s["policy"], s["seed"], s["task"]) for s in summary] == [("A1", 0, "A1"), ("MTL", 2, "B1")]
    assert summary[0]["summary"] == a1_result["summary"]
    E.write_results([dict(a1_result, task="A2")], tmp_path)  # a later call adds to summary.json
    assert len(json.loads((tmp_path / "summary.json").read_text())) == 3
    assert len(load_results(tmp_path)) == 3  # what `newton-go2 report` reads
    with pytest.raises(ValueError, match="two results"):
        E.write_results([a1_result, a1_result], tmp_path)


def test_cli_writes_results(ckpts, a1_result, tmp_path):
    out = tmp_path / "res"
    args = ["--checkpoint", str(ckpts["a1"]), "--task", "A1,A2", "--episodes", "8", "--num-envs", "4",
            "--episode-length-s", "0.4", "--device", "cpu", "--out", str(out)]  # fmt: skip
    res = CliRunner().invoke(eval_cmd, args)
    assert res.exit_code == 0, res.output
    assert (out / "A1_s0" / "A1.json").exists() and (out / "A1_s0" / "A2.json").exists()
    assert str(out / "A1_s0" / "A1.json") in res.output and str(out / "summary.json") in res.output
    summary = json.loads((out / "summary.json").read_text())
    assert [(s["policy"], s["seed"], s["task"]) for s in summary] == [("A1", 0, "A1"), ("A1", 0, "A2")]
    written = json.loads((out / "A1_s0" / "A1.json").read_text())
    assert written["summary"] == a1_result["summary"]  # the CLI and the API agree
    assert written["episodes"] == a1_result["episodes"]
    args[3] = "A1"  # --task
    res = CliRunner().invoke(eval_cmd, [*args, "--policy-name", "mine"])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "mine_s0" / "A1.json").read_text())["policy"] == "mine"
    # wall-clock of every pair goes to timings.jsonl, beside (not inside) the result JSON
    times = [json.loads(line) for line in (out / "timings.jsonl").read_text().splitlines()]
    assert [(t["policy"], t["task"]) for t in times] == [("A1", "A1"), ("A1", "A2"), ("mine", "A1")]
    assert all(t["wall_s"] > 0 and t["gpu"] is None and t["episodes"] == 8 for t in times)
    assert times[0]["env_steps"] == written["env_steps"] and "wall_s" not in written


def test_cli_skip_done_keeps_only_results_of_the_same_settings(ckpts, tmp_path):
    out = tmp_path / "res"
    args = ["--checkpoint", str(ckpts["a1"]), "--task", "A1,A2", "--episodes", "8", "--num-envs", "4",
            "--episode-length-s", "0.4", "--device", "cpu", "--out", str(out)]  # fmt: skip
    assert CliRunner().invoke(eval_cmd, args).exit_code == 0
    first = {t: (out / "A1_s0" / f"{t}.json").read_bytes() for t in ("A1", "A2")}
    (out / "A1_s0" / "A2.json").unlink()  # as if interrupted before its second pair
    res = CliRunner().invoke(eval_cmd, [*args, "--skip-done"])
    assert res.exit_code == 0, res.output
    assert f"A1_s0 on A1: kept {out / 'A1_s0' / 'A1.json'}" in res.output and "A1_s0 on A2: SR" in res.output
    assert {t: (out / "A1_s0" / f"{t}.json").read_bytes() for t in ("A1", "A2")} == first  # deterministic
    timings = [json.loads(line)["task"] for line in (out / "timings.jsonl").read_text().splitlines()]
    assert timings == ["A1", "A2", "A2"]  # the kept pair was not run again
    # any other setting (here the evaluation seed) is a different request: evaluated again
    res = CliRunner().invoke(eval_cmd, [*args, "--skip-done", "--seed", "1"])
    assert res.exit_code == 0 and "kept" not in res.output, res.output
    assert json.loads((out / "A1_s0" / "A1.json").read_text())["eval_seed"] == 1


def test_cli_help_has_examples():
    res = CliRunner().invoke(eval_cmd, ["--help"])
    assert res.exit_code == 0 and "Examples:" in res.output and "newton-go2 eval --checkpoint" in res.output


@pytest.mark.parametrize("extra, message", [
    (["--task", "A1,Z9"], "unknown task 'Z9'"),
    (["--episodes", "0"], "--episodes"),
    (["--levels", "0,12"], "out of range"),
    (["--policy-name", "a/b"], "folder name"),
])  # fmt: skip
def test_cli_refuses_bad_input(ckpts, tmp_path, extra, message):
    res = CliRunner().invoke(eval_cmd, ["--checkpoint", str(ckpts["a1"]), "--out", str(tmp_path), *extra])
    assert res.exit_code == 2 and message in res.output, res.output
    assert not (tmp_path / "summary.json").exists()


def test_cli_refuses_bad_checkpoints(ckpts, tmp_path):
    res = CliRunner().invoke(eval_cmd, ["--checkpoint", str(tmp_path / "missing.pt")])
    assert res.exit_code == 2 and "does not exist" in res.output
    res = CliRunner().invoke(eval_cmd, ["--checkpoint", str(ckpts["bad"]), "--task", "A1", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "observation size 100 does not fit task A1" in res.output, res.output
    error_lines = [line for line in res.output.splitlines() if line.startswith("Error")]
    assert len(error_lines) == 1
    garbage = tmp_path / "notes.pt"  # any file that torch.load cannot read: one line, exit 2
    garbage.write_text("not a checkpoint\n")
    res = CliRunner().invoke(eval_cmd, ["--checkpoint", str(garbage), "--task", "A1", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "cannot load checkpoint" in res.output and "Traceback" not in res.output
    assert res.output.strip().splitlines()[-1].endswith("(UnpicklingError)"), res.output
    res = CliRunner().invoke(eval_cmd, ["--checkpoint", str(ckpts["a1"]), "--checkpoint", str(ckpts["fall"]),
                                        "--policy-name", "x", "--out", str(tmp_path)])  # fmt: skip
    assert res.exit_code == 2 and "--policy-name needs a single --checkpoint" in res.output
    res = CliRunner().invoke(eval_cmd, ["--checkpoint", str(ckpts["a1"]), "--checkpoint", str(ckpts["a1"]),
                                        "--out", str(tmp_path)])  # fmt: skip
    assert res.exit_code == 2 and "both map to" in res.output
