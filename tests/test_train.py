"""Training on the CPU: a 2-iteration run writes a run folder and checkpoints that load with
weights_only=True; --resume continues the iteration count and optimiser state; configs and
schedules with unknown keys or bad values are refused by name."""

import json

import pytest
import torch
from click.testing import CliRunner

from newton_go2 import tasks as T
from newton_go2.cli import main
from newton_go2.train.run import anneal_weights, is_finished, load_checkpoint, out_of_time
from newton_go2.train.schedule import load_schedule
from newton_go2.util import read_chunks


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("logs")
    args = ["train", "--task", "A1", "--num-envs", "8", "--max-iterations", "2", "--log-root", str(root),
            "--run-name", "r0", "--save-interval", "1"]  # fmt: skip
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    return root / "A1" / "r0"


def test_run_folder_and_checkpoints(run_dir):
    assert {"config.json", "progress.jsonl", "model_0.pt", "model_1.pt"} <= {p.name for p in run_dir.iterdir()}
    assert list(run_dir.glob("events.out.tfevents.*")), "tensorboard scalars"
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["task"] == "A1" and cfg["num_envs"] == 8 and cfg["ppo"]["algorithm"]["learning_rate"] == 1e-3
    ckpt = torch.load(run_dir / "model_1.pt", weights_only=True)
    assert ckpt["iter"] == 1 and ckpt["infos"]["task"] == "A1" and ckpt["infos"]["obs_dim"] == 235
    rows = [json.loads(line) for line in (run_dir / "progress.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1] and all(r["steps_per_s"] > 0 for r in rows)
    assert is_finished(run_dir)  # 2 of 2 (the resume below raises the target to 3)


def test_resume_continues_iterations_and_optimiser(run_dir):
    before = load_checkpoint(run_dir / "model_1.pt")
    result = CliRunner().invoke(main, ["train", "--task", "A1", "--resume", str(run_dir), "--max-iterations", "3",
                                       "--note", "a second chunk"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "resumed" in result.output and "at iteration 2" in result.output
    assert "curriculum restored" in result.output  # levels and random streams go on, not restart
    assert "episodes restored" in result.output  # and every env's episode
    lr = before["optimizer_state_dict"]["param_groups"][0]["lr"]
    assert lr != 1e-3 and f"learning rate {lr:.6g}" in result.output  # the adaptive rate goes on too
    state = before["infos"]["env_state"]
    assert state["terrain_level"] == {"flat": [0] * 8} and state["rng_counter"] > 0
    after = load_checkpoint(run_dir)  # the latest: model_2.pt
    assert after["iter"] == 2
    adam_steps = lambda c: next(iter(c["optimizer_state_dict"]["state"].values()))["step"].item()  # noqa: E731
    assert adam_steps(after) == adam_steps(before) + 5 * 4  # 5 epochs x 4 mini-batches more
    rows = [json.loads(line)["iteration"] for line in (run_dir / "progress.jsonl").read_text().splitlines()]
    assert rows == [0, 1, 2]
    assert json.loads((run_dir / "config.json").read_text())["max_iterations"] == 3  # the resumed target
    assert is_finished(run_dir)
    cfg = json.loads((run_dir / "config.json").read_text())
    (run_dir / "config.json").write_text(json.dumps({**cfg, "max_iterations": 4}))  # as a raised target reads
    assert not is_finished(run_dir)
    (run_dir / "config.json").write_text(json.dumps(cfg))
    assert after["infos"]["wall_s"] > before["infos"]["wall_s"]  # wall-clock adds up over the chunks
    chunks = read_chunks(run_dir)  # one record per call, the second with its note
    assert [(c["first_iteration"], c["last_iteration"], c["note"]) for c in chunks] == [(0, 1, None), (2, 2, "a second chunk")]
    assert chunks[1]["env_steps"] == 8 * 24 and chunks[1]["gpu"] is None and chunks[1]["wall_s"] > 0


def test_resume_refuses_a_different_task(run_dir):
    result = CliRunner().invoke(main, ["train", "--task", "A2", "--resume", str(run_dir)])
    assert result.exit_code == 2 and "trained task A1, not A2" in result.output


@pytest.mark.parametrize("source", ["run", "weights_only"])
def test_init_from_loads_weights_and_starts_fresh(run_dir, tmp_path, source):
    """--init-from (C2 from A2): weights from a run folder, or the actor alone from a shipped
    weights-only checkpoint (fresh critic); iteration count and optimiser start anew."""
    from newton_go2.evaluate.demo import export_pretrained

    src = run_dir if source == "run" else export_pretrained(run_dir, "A1", tmp_path / "shipped")
    before = load_checkpoint(src)["actor_state_dict"]
    args = ["train", "--task", "A2", "--num-envs", "8", "--max-iterations", "1", "--log-root", str(tmp_path),
            "--run-name", "init", "--init-from", str(src)]  # fmt: skip
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert ("actor only, fresh critic" in result.output) == (source == "weights_only")
    after = load_checkpoint(tmp_path / "A2" / "init")
    assert after["iter"] == 0  # the count starts at 0
    adam_steps = next(iter(after["optimizer_state_dict"]["state"].values()))["step"].item()
    assert adam_steps == 5 * 4  # one iteration of a fresh optimiser
    w0, w1 = before["mlp.0.weight"], after["actor_state_dict"]["mlp.0.weight"]
    fresh = torch.nn.init.orthogonal_(torch.empty_like(w0), 2**0.5)  # any independent init is far away
    assert (w1 - w0).norm() < 0.1 * (fresh - w0).norm()  # started from the source's actor


def test_a_chunk_a_few_iterations_short_of_the_end_finishes_past_its_time_limit():
    """--time-limit stops a chunk once past it, unless its last iterations, at the chunk's own pace,
    fit in a tenth of the limit more (then it finishes and is evaluated in the same call)."""
    # 100 s limit, 0.4 s an iteration (set-up excluded): 11 left need 4.4 s, 30 left need 12 s
    assert not out_of_time(100, 101, 92, 230, 11) and out_of_time(100, 101, 92, 230, 30)
    assert not out_of_time(100, 99, 92, 230, 30)  # not past the limit yet
    assert not out_of_time(None, 1e9, 1e9, 1, 10**6)  # no limit


def test_b2_annealing_is_linear_over_35_percent():
    w0 = anneal_weights(T.B2, 0, 1000)
    assert w0["base_height_l2"] == -10.0 and w0["flat_orientation_l2"] == -5.0
    mid = anneal_weights(T.B2, 175, 1000)
    assert mid["base_height_l2"] == pytest.approx(-10.0 + 0.5 * 6.5)
    end = anneal_weights(T.B2, 350, 1000)
    assert end["base_height_l2"] == -3.5 and end["flat_orientation_l2"] == -2.0
    assert anneal_weights(T.B1, 0, 1000) is None


def test_seed_schedule_ships():
    s = load_schedule("seed_mtl")
    assert [p.name for p in s.phases] == ["P0", "P1 step-up", "P1 ramp", "P2"]
    assert [p.iterations for p in s.phases] == [1500, 500, 100, 200]
    assert [p.level_cap for p in s.phases] == [2, 0, 1, 2]
    assert s.phases[2].terrain_shares == {"flat": 0.10, "rough": 0.10, "stairs": 0.75, "gap": 0.05}
    assert s.task_overrides(s.phases[1])["B2"].commands.vx == (0.25, 0.6)
    # the same phases as the seed's code ran them: fresh levels U{0..c} per phase, no cap but the
    # step-up's on stairs (its easier steps); shares, rates and overrides as in seed_mtl
    m = load_schedule("seed_mtl_maxinit")
    assert [p.init_level_max for p in m.phases] == [2, 0, 1, 2]
    assert [p.level_cap for p in m.phases] == [9, {"stairs": 3}, 9, 9]
    assert [(p.name, p.iterations, p.learning_rate, p.terrain_shares, p.tasks) for p in m.phases] == [
        (p.name, p.iterations, p.learning_rate, p.terrain_shares, p.tasks) for p in s.phases]


@pytest.mark.parametrize("phase, message", [
    ({"iterations": 1, "lr": 0.1}, "unknown key 'lr'"),
    ({"iterations": 0}, "'iterations' must be an integer >= 1"),
    ({"iterations": 1, "terrain_shares": {"ice": 1.0}}, "unknown terrain 'ice'"),
    ({"iterations": 1, "level_cap": 12}, "'level_cap' must be an integer in 0..9"),
    ({"iterations": 1, "level_cap": {"ice": 1}}, "level_cap: unknown terrain 'ice'"),
    ({"iterations": 1, "level_cap": {"stairs": -1}}, "'level_cap' values must be integers in 0..9"),
    ({"iterations": 1, "init_level_max": 10}, "'init_level_max' must be an integer in 0..9"),
    ({"iterations": 1, "tasks": {"B2": {"commandz": {}}}}, "unknown key 'commandz'"),
    ({"iterations": 1, "tasks": {"B2": {"rewards": {"weights": {"jump": 1.0}}}}}, "unknown reward term 'jump'"),
    ({"iterations": 1, "tasks": {"B2": {"commands": {"vx": "fast"}}}}, "CommandCfg.vx must be a list of 2 values"),
])  # fmt: skip
def test_schedule_errors_name_the_key(tmp_path, phase, message):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"phases": [phase]}))
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(".", r"\.")):
        load_schedule(path)
    result = CliRunner().invoke(main, ["train", "--task", "MTL", "--schedule", str(path)])
    assert result.exit_code == 2 and message in result.output


def test_task_overrides_refuse_unknown_keys():
    with pytest.raises(ValueError, match="unknown key 'speed'"):
        T.with_overrides(T.B1, {"speed": 1})
    assert T.with_overrides(T.B1, {"max_init_level": 3}).max_init_level == 3
    assert T.B1.max_init_level == 5  # the registered config is untouched


def test_task_config_refuses_bad_fields_by_name():
    import dataclasses

    with pytest.raises(ValueError, match="history_len must be >= 0, got -1"):
        dataclasses.replace(T.MTL_INFER, history_len=-1)
    with pytest.raises(ValueError, match="terrain_proportions has 3 entries for 4 terrain types"):
        dataclasses.replace(T.MTL, terrain_proportions=(0.5, 0.25, 0.25))
    with pytest.raises(ValueError, match="history_len must be >= 0"):  # overrides go through the same check
        T.with_overrides(T.B1, {"history_len": -2})


def test_cli_refuses_bad_values(tmp_path):
    runner = CliRunner()
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    for args, needle in [(["train", "--task", "Z9"], "unknown task 'Z9'"),
                         (["train", "--task", "A1", "--num-envs", "0"], "--num-envs"),
                         (["train", "--task", "A1", "--device", "tpu"], "unknown device 'tpu'"),
                         (["train", "--task", "B1", "--schedule", "seed_mtl"], "is a specialist"),
                         # refused before any env is built, and nothing is written
                         (["train", "--task", "A1", "--init-from", str(garbage), "--log-root", str(tmp_path / "logs")],
                          f"cannot load checkpoint {garbage}")]:  # fmt: skip
        result = runner.invoke(main, args)
        assert result.exit_code == 2 and needle in result.output, result.output
    assert not (tmp_path / "logs").exists()


def test_resume_refuses_other_envs_seed_schedule_or_gradient_surgery(tmp_path):
    """A resume keeps what the run was started with; another value is refused by name before any env is built."""
    run = tmp_path / "mtl_run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"task": "MTL", "num_envs": 8, "seed": 0, "schedule": {"name": "auto"},
                                                 "ppo": {"algorithm": {"class_name": "PPO"}}}))  # fmt: skip
    runner = CliRunner()
    for extra, needle in [([], "was started with --schedule auto, not none"),
                          (["--schedule", "auto-uncapped"], "was started with --schedule auto, not auto-uncapped"),
                          (["--schedule", "auto", "--pcgrad"], "was started with gradient surgery none, not pcgrad"),
                          (["--schedule", "auto", "--num-envs", "16"], "was started with --num-envs 8, not 16"),
                          (["--schedule", "auto", "--seed", "2"], "was started with --seed 0, not 2"),
                          (["--schedule", "auto", "--init-from", str(run)], f"was started with --init-from none, not {run}")]:
        result = runner.invoke(main, ["train", "--task", "MTL", "--resume", str(run), *extra])
        assert result.exit_code == 2 and needle in result.output, result.output
    assert sorted(p.name for p in run.iterdir()) == ["config.json"]


def test_git_sha_names_the_copied_commit(monkeypatch):
    from newton_go2.train.run import _git_sha

    monkeypatch.setenv("NG2_GIT_SHA", "0123abc")
    assert _git_sha() == "0123abc"
    monkeypatch.delenv("NG2_GIT_SHA")
    assert _git_sha() != "0123abc"


def test_phased_run_resumes_its_levels_on_the_phase_layout(tmp_path):
    """A resume re-applies the phase first and then restores the levels, so the levels saved for
    the phase's terrain types land on the envs that play those types after the resume."""
    from newton_go2.train.run import train

    path = tmp_path / "two_phases.json"
    path.write_text(json.dumps({"name": "two", "phases": [
        {"iterations": 1, "level_cap": 0, "terrain_shares": {"flat": 0.5, "rough": 0.5}},
        {"iterations": 2, "level_cap": 1, "terrain_shares": {"stairs": 1.0}}]}))  # fmt: skip
    kw = dict(device="cpu", log_root=tmp_path, env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}},
              echo=lambda *a, **k: None)  # fmt: skip
    first = train("MTL", 8, 2, schedule=load_schedule(path), run_name="phased", **kw)
    ckpt = load_checkpoint(first.checkpoint)
    state = ckpt["infos"]["env_state"]
    assert set(state["terrain_level"]) == {"stairs"} and len(state["terrain_level"]["stairs"]) == 8  # P1: all stairs
    assert 0 in state["terrain_level"]["stairs"]  # start levels U{0, 1}: some envs on 0
    state["terrain_level"]["stairs"] = [1] * 8  # as if every env had climbed a level before the stop
    del ckpt["infos"]["episodes"]  # as a checkpoint saved before session 52 (else the episodes set the levels)
    torch.save(ckpt, first.checkpoint)
    lines = []
    train("MTL", 8, 3, schedule=load_schedule(path), resume=first.run_dir, **{**kw, "echo": lines.append})
    assert any("curriculum restored" in line for line in lines), lines
    assert any("keeps no episodes" in line for line in lines), lines
    after = load_checkpoint(first.run_dir / "model_2.pt")["infos"]["env_state"]
    assert after["terrain_level"] == {"stairs": [1] * 8}  # every env, not only those on stairs before P1


def test_a_phase_that_draws_fresh_levels_keeps_them_across_a_resume_at_its_start(tmp_path):
    """seed_mtl_maxinit's phases redraw every env's level at their switch (the seed's phases were
    new runs): a run stopped just before such a phase and resumed gets the same draw, not the
    saved levels: its log shows the levels a run without the stop shows (the rest of a resume at a
    phase start is not bit-exact: every env re-spawns there anyway, see the test above)."""
    from newton_go2.train.run import train

    path = tmp_path / "maxinit.json"
    path.write_text(json.dumps({"name": "maxinit", "phases": [
        {"iterations": 1, "init_level_max": 0, "level_cap": 3, "terrain_shares": {"flat": 0.5, "rough": 0.5}},
        {"iterations": 2, "init_level_max": 3, "level_cap": {"stairs": 1},
         "terrain_shares": {"flat": 0.5, "stairs": 0.5}}]}))  # fmt: skip
    kw = dict(device="cpu", log_root=tmp_path, save_interval=1,
              env_kwargs={"terrain": {"num_rows": 4, "num_cols": 4, "border": 1.0}})  # fmt: skip
    lines = []
    straight = train("MTL", 8, 3, schedule=load_schedule(path), run_name="straight", **kw, echo=lines.append)
    assert any("phase 1: from iteration 1" in line and "levels redrawn U{0..3}" in line for line in lines), lines
    first = train("MTL", 8, 1, schedule=load_schedule(path), run_name="chunked", **kw, echo=lambda *a, **k: None)
    assert load_checkpoint(first.checkpoint)["infos"]["env_state"]["terrain_level"].keys() <= {"flat", "rough"}
    train("MTL", 8, 3, schedule=load_schedule(path), resume=first.run_dir, **kw, echo=lambda *a, **k: None)

    def levels(run):  # the levels each iteration logged: the curriculum's and the one played
        return [(row["iteration"], row["terrain_level"], row["played_level"]) for row in
                map(json.loads, (tmp_path / "MTL" / run / "progress.jsonl").read_text().splitlines())]  # fmt: skip

    assert levels("straight") == levels("chunked") and levels("straight")[0][1:] == (0.0, 0.0)
    assert levels("straight")[1][1] > levels("straight")[1][2] > 0  # the P1 draw, played under the stairs cap


def test_ctrl_c_and_sigterm_stop_after_the_iteration_in_progress(tmp_path, monkeypatch):
    """A signal during an iteration's rollout lets that iteration finish, saves it and stops; the
    log, the checkpoint and chunks.jsonl agree on the last iteration, and a resume goes on from it."""
    import signal

    from newton_go2.env.go2_env import Go2Env

    original_step = Go2Env.step
    for signum, name in [(signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM")]:
        calls = {"n": 0}

        def step_then_signal(self, actions, calls=calls, signum=signum):
            calls["n"] += 1
            if calls["n"] == 30:  # in the second iteration's rollout (24 steps an iteration)
                signal.raise_signal(signum)
            return original_step(self, actions)

        monkeypatch.setattr(Go2Env, "step", step_then_signal)
        args = ["train", "--task", "A1", "--num-envs", "4", "--max-iterations", "5", "--log-root", str(tmp_path),
                "--run-name", name, "--save-interval", "100"]  # fmt: skip
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
        assert f"stopped by {name} after iteration 1" in result.output
        run = tmp_path / "A1" / name
        assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_1.pt"]
        assert load_checkpoint(run)["iter"] == 1
        rows = [json.loads(line)["iteration"] for line in (run / "progress.jsonl").read_text().splitlines()]
        assert rows == [0, 1] and read_chunks(run)[-1]["last_iteration"] == 1
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handlers are put back
    monkeypatch.setattr(Go2Env, "step", original_step)
    result = CliRunner().invoke(main, ["train", "--task", "A1", "--resume", str(tmp_path / "A1" / "SIGINT"),
                                       "--max-iterations", "3"])  # fmt: skip
    assert result.exit_code == 0 and "resumed" in result.output and "at iteration 2" in result.output, result.output
    progress = (tmp_path / "A1" / "SIGINT" / "progress.jsonl").read_text()
    rows = [json.loads(line)["iteration"] for line in progress.splitlines()]
    assert rows == [0, 1, 2]


def test_a_run_in_chunks_equals_one_run_without_a_stop(tmp_path):
    """2 iterations, a stop, 2 more from the checkpoint give the same weights, optimiser state and
    log as 4 in one go (CPU): every env's episode, the running returns and torch's random streams
    go on. A phase start is the one exception (every env re-spawns there anyway), said in the log."""
    from newton_go2.train.run import train

    kw = dict(device="cpu", log_root=tmp_path, save_interval=1, echo=lambda *a, **k: None)
    straight = load_checkpoint(train("A1", 8, 4, run_name="straight", **kw).checkpoint)
    first = train("A1", 8, 2, run_name="chunked", **kw)
    lines = []
    chunked = load_checkpoint(train("A1", 8, 4, resume=first.run_dir, **{**kw, "echo": lines.append}).checkpoint)
    assert any("episodes restored" in line for line in lines), lines
    for key in ("actor_state_dict", "critic_state_dict"):
        assert all(torch.equal(straight[key][k], chunked[key][k]) for k in straight[key]), key
    exp_avg = [s["exp_avg"] for s in straight["optimizer_state_dict"]["state"].values()]
    assert all(torch.equal(a, s["exp_avg"]) for a, s in zip(exp_avg, chunked["optimizer_state_dict"]["state"].values()))

    def rows(run):  # the log without its timings
        timing = {"steps_per_s", "collect_s", "learn_s"}
        return [{k: v for k, v in json.loads(line).items() if k not in timing}
                for line in (tmp_path / "A1" / run / "progress.jsonl").read_text().splitlines()]  # fmt: skip

    assert json.dumps(rows("straight")) == json.dumps(rows("chunked"))
    # before the episodes were kept, the resumed chunk re-spawned every env: its log went elsewhere
    ckpt = load_checkpoint(first.run_dir / "model_1.pt")
    del ckpt["infos"]["episodes"]
    torch.save(ckpt, tmp_path / "old.pt")
    old = tmp_path / "A1" / "old"
    old.mkdir()
    (old / "config.json").write_text((first.run_dir / "config.json").read_text())
    (tmp_path / "old.pt").rename(old / "model_1.pt")
    train("A1", 8, 4, resume=old, **kw)
    assert json.dumps(rows("old")) != json.dumps(rows("straight")[2:])


def test_an_auto_scheduled_run_in_chunks_equals_one_without_a_stop(tmp_path):
    """The same for the multi-task env under ``--schedule auto``: the resumed envs go on with their
    episodes, so the schedule waits out no new warm-up (its update count matches the run without a
    stop: 3 updates after a one-iteration warm-up, not 2)."""
    from newton_go2.train.auto_schedule import AutoSchedule
    from newton_go2.train.run import train

    kw = dict(device="cpu", log_root=tmp_path, save_interval=1, echo=lambda *a, **k: None,
              env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}})  # fmt: skip

    def auto():
        return AutoSchedule(warmup=1, cap_every=1, min_episodes=1)

    straight = load_checkpoint(train("MTL", 8, 4, run_name="straight", schedule=auto(), **kw).checkpoint)
    first = train("MTL", 8, 2, run_name="chunked", schedule=auto(), **kw)
    chunked = load_checkpoint(train("MTL", 8, 4, resume=first.run_dir, schedule=auto(), **kw).checkpoint)
    assert chunked["infos"]["auto_schedule"] == straight["infos"]["auto_schedule"]
    assert straight["infos"]["auto_schedule"]["calls"] == 3
    actor = straight["actor_state_dict"]
    assert all(torch.equal(actor[k], chunked["actor_state_dict"][k]) for k in actor)
