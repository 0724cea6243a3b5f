"""Distillation of the specialists into the multi-task policy: the teacher answers every env with its
own task's specialist, bad teacher lists are refused by name, and a short CPU run trains a student
that evaluation loads like any multi-task actor and that --resume continues."""

import io
import json

import pytest
import torch
from click.testing import CliRunner
from tensordict import TensorDict

from newton_go2 import tasks as T
from newton_go2.cli import main
from newton_go2.kernels.terms import obs_dim
from newton_go2.train.config import ppo_cfg
from newton_go2.train.distill import SpecialistTeacher, parse_teachers, teacher_tasks
from newton_go2.train.policy import load_policy
from newton_go2.train.run import load_checkpoint

SPECIALISTS = ("A2", "B1", "B2", "C2")


def _fake_specialist(path, task: str, seed: int, dim: int = 235):
    """A weights-only checkpoint of a randomly initialised actor of ``task`` (as export_pretrained writes)."""
    from rsl_rl.utils import resolve_callable

    torch.manual_seed(seed)
    cfg = dict(ppo_cfg(T.load_task(task))["actor"])
    model = resolve_callable(cfg.pop("class_name"))(
        TensorDict({"policy": torch.zeros(1, dim)}, batch_size=[1]), {"actor": ["policy"]}, "actor", 12, **cfg)
    buf = io.BytesIO()
    torch.save({"actor_state_dict": model.state_dict(), "iter": 0,
                "infos": {"task": task, "obs_dim": dim, "seed": 0, "conditioned": dim != 235}}, buf)  # fmt: skip
    path.write_bytes(buf.getvalue())
    return str(path)


@pytest.fixture(scope="module")
def teachers(tmp_path_factory):
    root = tmp_path_factory.mktemp("specialists")
    return {t: _fake_specialist(root / f"{t}.pt", t, k) for k, t in enumerate(SPECIALISTS)}


def test_teacher_tasks_follow_the_env_slots():
    assert teacher_tasks(T.load_task("MTL")) == list(SPECIALISTS)
    with pytest.raises(ValueError, match="B1 is a specialist"):
        teacher_tasks(T.load_task("B1"))


def test_teacher_routes_each_env_to_its_specialist(teachers):
    n = 16
    dummy = TensorDict({"critic": torch.zeros(1, obs_dim(True)), "task": torch.zeros(1, 1)}, batch_size=[1])
    teacher = SpecialistTeacher(dummy, {"teacher": ["critic"]}, "teacher", 12, checkpoints=teachers,
                                task_names=list(SPECIALISTS))  # fmt: skip
    gen = torch.Generator().manual_seed(0)
    critic = torch.randn(n, obs_dim(True), generator=gen)
    slot = torch.arange(n) % len(SPECIALISTS)
    obs = TensorDict({"critic": critic, "task": slot.unsqueeze(1).float()}, batch_size=[n])
    actions = teacher(obs)
    assert actions.shape == (n, 12)
    for k, name in enumerate(SPECIALISTS):
        own = load_policy(teachers[name])(TensorDict({"policy": critic[:, :235]}, batch_size=[n]))
        torch.testing.assert_close(actions[slot == k], own[slot == k])
    # the members differ, so routing matters
    assert not torch.allclose(actions[slot == 0][:1], load_policy(teachers["B1"])(
        TensorDict({"policy": critic[slot == 0][:1, :235]}, batch_size=[1])))
    assert not any(p.requires_grad for p in teacher.parameters())


def test_teacher_refuses_a_wrong_checkpoint(teachers, tmp_path):
    dummy = TensorDict({"critic": torch.zeros(1, obs_dim(True)), "task": torch.zeros(1, 1)}, batch_size=[1])
    wrong = dict(teachers, C2=_fake_specialist(tmp_path / "mtl.pt", "MTL", 9, dim=239))
    with pytest.raises(ValueError, match="reads 239 observations"):
        SpecialistTeacher(dummy, {}, "teacher", 12, checkpoints=wrong, task_names=list(SPECIALISTS))
    swapped = dict(teachers, C2=teachers["B2"])
    with pytest.raises(ValueError, match="teacher for C2 .* is a B2 policy"):
        SpecialistTeacher(dummy, {}, "teacher", 12, checkpoints=swapped, task_names=list(SPECIALISTS))


def test_parse_teachers_names_the_bad_item(teachers, tmp_path):
    mtl = T.load_task("MTL")
    text = ",".join(f"{k}={v}" for k, v in teachers.items())
    assert parse_teachers(text, mtl) == teachers
    with pytest.raises(ValueError, match="no checkpoint for C2"):
        parse_teachers(",".join(f"{k}={v}" for k, v in teachers.items() if k != "C2"), mtl)
    with pytest.raises(ValueError, match="'A1' in MTL"):
        parse_teachers(text + f",A1={teachers['A2']}", mtl)
    with pytest.raises(ValueError, match="not TASK=CHECKPOINT"):
        parse_teachers("A2", mtl)
    # each teacher is loaded and checked here, before any env is built
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=f"cannot load checkpoint {garbage}"):
        parse_teachers(text.replace(str(teachers["C2"]), str(garbage)), mtl)
    with pytest.raises(ValueError, match="teacher for C2 .* is a B2 policy"):
        parse_teachers(text.replace(str(teachers["C2"]), str(teachers["B2"])), mtl)


def test_distillation_run_trains_resumes_and_evaluates(teachers, tmp_path):
    spec = ",".join(f"{k}={v}" for k, v in teachers.items())
    args = ["train", "--task", "MTL", "--num-envs", "8", "--max-iterations", "4", "--log-root", str(tmp_path),
            "--run-name", "d0", "--save-interval", "1", "--distill-from", spec]  # fmt: skip
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    run = tmp_path / "MTL" / "d0"
    rows = [json.loads(ln) for ln in (run / "progress.jsonl").read_text().splitlines()]
    loss = [r["loss/behavior"] for r in rows]
    assert len(loss) == 4 and loss[-1] < loss[0], loss  # the student moves towards its teachers
    gaps = [{k.split("/")[1]: v for k, v in r.items() if k.startswith("imitation/")} for r in rows]
    assert all(g and set(g) <= {"A2", "B1", "B2", "C2"} for g in gaps), gaps  # per task, where it had envs
    assert all(v > 0.008 for g in gaps for v in g.values())  # sampled at std 0.1: at least about 0.1^2
    shared = set(gaps[0]) & set(gaps[-1])
    assert sum(gaps[-1][t] for t in shared) < sum(gaps[0][t] for t in shared), gaps
    ckpt = load_checkpoint(run)
    assert {"student_state_dict", "teacher_state_dict", "optimizer_state_dict"} <= set(ckpt)
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["ppo"]["teacher"]["checkpoints"] == teachers and cfg["ppo"]["algorithm"]["class_name"] == "Distillation"
    policy = load_policy(run)  # evaluation loads the student as the multi-task actor
    assert policy.task == "MTL" and policy.obs_dim == 239 and policy.iteration == 3
    from newton_go2.evaluate.demo import export_pretrained  # and it ships weights-only like any actor

    shipped = load_checkpoint(export_pretrained(run, "MTL-distill", tmp_path / "shipped", command="test"))
    assert set(shipped) == {"actor_state_dict", "iter", "infos"}
    for key, value in ckpt["student_state_dict"].items():
        assert torch.equal(shipped["actor_state_dict"][key], value), key
    # a resume keeps the teachers without being told them again
    result = CliRunner().invoke(main, ["train", "--task", "MTL", "--resume", str(run), "--max-iterations", "5"])
    assert result.exit_code == 0, result.output
    assert load_checkpoint(run)["iter"] == 4
    result = CliRunner().invoke(main, args[:-2] + ["--distill-from", spec, "--pcgrad"])
    assert result.exit_code != 0 and "distillation takes no --pcgrad" in result.output
    # PPO fine-tuning from the student: --init-from takes it as the actor
    result = CliRunner().invoke(main, ["train", "--task", "MTL", "--num-envs", "8", "--max-iterations", "1",
                                       "--log-root", str(tmp_path), "--run-name", "ft", "--init-from", str(run)])  # fmt: skip
    assert result.exit_code == 0, result.output
    tuned = load_checkpoint(tmp_path / "MTL" / "ft")
    student = load_checkpoint(run)["student_state_dict"]
    assert "actor_state_dict" in tuned and tuned["actor_state_dict"].keys() == student.keys()
    first = next(k for k in student if k.endswith("weight"))  # one PPO iteration moves it a little, a fresh init a lot
    moved = (tuned["actor_state_dict"][first] - student[first]).abs().mean()
    assert moved < 0.2 * student[first].abs().mean(), (first, float(moved))
    # and that PPO run cannot turn into a distillation on resume
    result = CliRunner().invoke(main, ["train", "--task", "MTL", "--resume", str(tmp_path / "MTL" / "ft"),
                                       "--distill-from", spec])  # fmt: skip
    assert result.exit_code != 0 and "is a PPO run; it cannot switch to distillation" in result.output
