"""``newton-go2 play``: rollout recording, time-sampled USD, GIF preview, ONNX / TorchScript export (CPU)."""

import sys
import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict

STEPS = 30


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A checkpoint in newton-go2 train's format with random (non-zero) actor weights."""
    from rsl_rl.models import MLPModel

    from newton_go2.kernels.terms import obs_dim
    from newton_go2.tasks import load_task
    from newton_go2.train.config import ppo_cfg

    torch.manual_seed(0)
    cfg = ppo_cfg(load_task("A1"))
    dim = obs_dim(False)
    dummy = TensorDict({"policy": torch.zeros(1, dim), "critic": torch.zeros(1, dim)}, batch_size=[1])
    models = {}
    for name, out in (("actor", 12), ("critic", 1)):
        kw = dict(cfg[name])
        kw.pop("class_name")
        models[name] = MLPModel(dummy, cfg["obs_groups"], name, out, **kw)
    optim = torch.optim.Adam([*models["actor"].parameters(), *models["critic"].parameters()])
    ckpt = {"actor_state_dict": models["actor"].state_dict(), "critic_state_dict": models["critic"].state_dict(),
            "optimizer_state_dict": optim.state_dict(), "iter": 0,
            "infos": {"task": "A1", "seed": 0, "num_envs": 1, "obs_dim": dim, "conditioned": False}}  # fmt: skip
    path = tmp_path_factory.mktemp("ckpt") / "model_0.pt"
    torch.save(ckpt, path)
    return path


@pytest.fixture(scope="module")
def policy(checkpoint):
    from newton_go2.train.policy import load_policy

    return load_policy(checkpoint)


@pytest.fixture(scope="module")
def result(policy):
    from newton_go2.evaluate.play import rollout

    return rollout(policy, "A1", steps=STEPS, device="cpu", seed=0)


def test_rollout_arrays(result):
    assert result["body_q"].shape == (STEPS + 1, 13, 7)
    assert result["base_pos"].shape == (STEPS + 1, 3)
    assert result["commands"].shape == (STEPS, 3)
    assert result["rewards"].shape == (STEPS,) and result["dones"].shape == (STEPS,)
    assert np.isfinite(result["body_q"]).all()
    np.testing.assert_allclose(np.linalg.norm(result["body_q"][..., 3:], axis=-1), 1.0, atol=1e-4)
    np.testing.assert_array_equal(result["base_pos"], result["body_q"][:, 0, :3])
    assert result["fps"] == pytest.approx(50.0) and result["terrain"] is None


def test_rollout_is_deterministic(policy, result):
    from newton_go2.evaluate.play import rollout

    again = rollout(policy, "A1", steps=5, device="cpu", seed=0)
    np.testing.assert_allclose(again["body_q"], result["body_q"][:6], atol=1e-5)


def test_rollout_bad_input(policy):
    from newton_go2.evaluate.play import rollout

    with pytest.raises(ValueError, match="level"):
        rollout(policy, "A1", steps=2, level=1)  # the plane has one level
    with pytest.raises(ValueError, match="steps"):
        rollout(policy, "A1", steps=0)
    with pytest.raises(ValueError, match="unknown task"):
        rollout(policy, "Z9", steps=2)
    with pytest.raises(ValueError, match="observations"):
        rollout(policy, "MTL", steps=2)  # 239 observations, the policy takes 235


@pytest.mark.parametrize("name", ["MTL_s0", "MTL-infer_s0"])
def test_rollout_plays_the_multi_task_policies_on_a_benchmark_task(name):
    """As `eval` builds the env: the conditioned MTL (239 observations) is told A1's terrain, and the
    terrain-inferring actor gets its proprioceptive history group (it used to fail on the missing
    "history" key, and MTL on a 235-observation env)."""
    from pathlib import Path

    from newton_go2.evaluate.play import rollout

    ckpt = Path(__file__).parents[1] / "newton_go2" / "pretrained" / f"{name}.pt"
    if not ckpt.is_file():
        pytest.skip(f"{ckpt} is held back (scripts/gpu/slim.sh out)")
    out = rollout(ckpt, "A1", steps=3, device="cpu", seed=0)
    assert out["body_q"].shape == (4, 13, 7) and np.isfinite(out["body_q"]).all()
    assert not np.allclose(out["body_q"][3], out["body_q"][0])  # it moved


def test_usd_time_samples(result, tmp_path):
    from pxr import Usd, UsdGeom

    from newton_go2.evaluate.play import skeleton
    from newton_go2.scenes import go2
    from newton_go2.scenes.rollout_usd import write_rollout_usd

    body_q = result["body_q"]
    path = write_rollout_usd(tmp_path / "rollout.usda", body_q, result["fps"], result["terrain"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left behind
    stage = Usd.Stage.Open(str(path))
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == STEPS
    assert stage.GetTimeCodesPerSecond() == pytest.approx(50.0)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0

    def world(prim_path, k):
        return UsdGeom.Xformable(stage.GetPrimAtPath(prim_path)).ComputeLocalToWorldTransform(Usd.TimeCode(k))

    base = "/Rollout/go2/base"
    assert stage.GetPrimAtPath(base).GetAttribute("xformOp:translate").GetNumTimeSamples() == STEPS + 1
    p0, p1 = np.array(world(base, 0).ExtractTranslation()), np.array(world(base, STEPS).ExtractTranslation())
    assert np.abs(p1 - p0).max() > 1e-3  # the base moves
    k = 17
    for b, name in enumerate(go2.BODY_NAMES):
        m = world(f"/Rollout/go2/{name}", k)
        np.testing.assert_allclose(np.array(m.ExtractTranslation()), body_q[k, b, :3], atol=1e-5)
        q = m.ExtractRotationQuat()  # (w, xyz) vs recorded (xyz, w), up to sign
        quat = np.array([*q.GetImaginary(), q.GetReal()])
        assert min(np.abs(quat - body_q[k, b, 3:]).max(), np.abs(quat + body_q[k, b, 3:]).max()) < 1e-4
    # the foot sphere sits where the preview draws the foot (orientation convention end to end)
    foot = np.array(world("/Rollout/go2/FL_calf/foot", k).ExtractTranslation())
    np.testing.assert_allclose(foot, skeleton(body_q)["legs"][k, 0, 3], atol=1e-5)
    trunk = UsdGeom.Cube(stage.GetPrimAtPath(f"{base}/trunk"))
    assert trunk and trunk.GetSizeAttr().Get() == 2.0
    assert UsdGeom.Capsule(stage.GetPrimAtPath("/Rollout/go2/FL_thigh/thigh"))
    ground = UsdGeom.Mesh(stage.GetPrimAtPath("/Rollout/Terrain/Surface"))
    pts = np.array(ground.GetPointsAttr().Get())
    assert len(pts) == 4 and np.ptp(pts[:, 0]) >= 100.0 and np.abs(pts[:, 2]).max() == 0.0


def test_usd_heightfield_terrain_is_cropped(tmp_path):
    from pxr import Usd, UsdGeom

    from newton_go2.scenes.rollout_usd import write_rollout_usd
    from newton_go2.scenes.terrain import TerrainCfg, generate_terrain

    terrain = generate_terrain(TerrainCfg(types=("gap",), proportions=(1.0,), num_rows=2, num_cols=3, border=4.0))
    assert terrain.pit.any()
    body_q = np.zeros((5, 13, 7))
    body_q[..., 6] = 1.0
    body_q[:, :, :3] = terrain.tile_origins[1, 1] + np.array([0.0, 0.0, 0.35])
    body_q[:, :, 0] += np.linspace(0.0, 1.0, 5)[:, None]
    path = write_rollout_usd(tmp_path / "r.usdc", body_q, 50.0, terrain)
    stage = Usd.Stage.Open(str(path))
    pts = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Rollout/Terrain/Surface")).GetPointsAttr().Get())
    full_x = (terrain.heights.shape[1] - 1) * terrain.resolution  # 32 m
    assert 12.0 <= np.ptp(pts[:, 0]) <= 13.5 < full_x and 12.0 <= np.ptp(pts[:, 1]) <= 13.5
    assert pts[:, 2].min() < -1.0  # pits stay deep
    with pytest.raises(ValueError, match="suffix"):
        write_rollout_usd(tmp_path / "r.txt", body_q, 50.0)
    with pytest.raises(ValueError, match="shape"):
        write_rollout_usd(tmp_path / "r.usda", body_q[:, :5], 50.0)


def test_preview_gif(result, tmp_path):
    from PIL import Image

    from newton_go2.evaluate.play import write_preview_gif

    path = write_preview_gif(result["body_q"], tmp_path / "rollout.gif", fps=25, stride=2, title="A1",
                             commands=result["commands"])  # fmt: skip
    with Image.open(path) as im:
        assert im.n_frames == len(range(0, STEPS + 1, 2)) > 1
        frames = []
        for i in (0, im.n_frames - 1):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB"), np.int16))
    assert np.abs(frames[0] - frames[1]).max() > 0  # the picture changes (time, pose)


def test_preview_gif_on_terrain(tmp_path):
    from PIL import Image

    from newton_go2.evaluate.play import write_preview_gif
    from newton_go2.scenes.terrain import TerrainCfg, generate_terrain

    terrain = generate_terrain(TerrainCfg(types=("stairs",), proportions=(1.0,), num_rows=1, num_cols=1, border=0.0))
    body_q = np.zeros((4, 13, 7))
    body_q[..., 6] = 1.0
    body_q[..., 2] = 0.3
    path = write_preview_gif(body_q, tmp_path / "t.gif", stride=1, terrain=terrain)
    with Image.open(path) as im:
        assert im.n_frames == 4


def test_export_jit(policy, tmp_path):
    from newton_go2.evaluate.play import export_jit

    path = export_jit(policy, tmp_path / "policy.pt")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13: "torch.jit.load is deprecated"
        model = torch.jit.load(str(path))
    obs = torch.randn(5, policy.obs_dim)
    expected = policy(TensorDict({"policy": obs}, batch_size=[5]))
    torch.testing.assert_close(model(obs), expected, rtol=1e-5, atol=1e-5)
    assert expected.abs().max() > 0


def test_export_jit_of_the_terrain_inferring_actor_matches_it(tmp_path):
    """MTL-infer's actor (a classifier on the scan and the proprioceptive history) exports as one
    input, the policy observation then the history group, and acts as the actor does on the groups."""
    from pathlib import Path

    from newton_go2.evaluate.play import export_jit
    from newton_go2.train.policy import load_policy

    ckpt = Path(__file__).parents[1] / "newton_go2" / "pretrained" / "MTL-infer_s0.pt"
    if not ckpt.is_file():
        pytest.skip(f"{ckpt} is held back (scripts/gpu/slim.sh out)")
    policy = load_policy(ckpt)
    hist = policy.actor.history_dim
    assert hist > 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        model = torch.jit.load(str(export_jit(policy, tmp_path / "policy.pt")))
    torch.manual_seed(0)
    obs, history = torch.randn(6, policy.obs_dim), torch.randn(6, hist)
    expected = policy(TensorDict({"policy": obs, "history": history}, batch_size=[6]))
    torch.testing.assert_close(model(torch.cat([obs, history], dim=-1)), expected, rtol=1e-5, atol=1e-5)
    # the history is read: another history changes the classifier's probabilities, and so the actions
    assert not torch.allclose(model(torch.cat([obs, 3 * history], dim=-1)), expected)


def test_export_onnx(policy, tmp_path):
    from newton_go2.evaluate.play import ONNX_HINT, export_onnx, onnx_missing

    if onnx_missing():
        with pytest.raises(RuntimeError, match="pip install onnx onnxscript"):
            export_onnx(policy, tmp_path / "policy.onnx")
        pytest.skip(ONNX_HINT)
    path = export_onnx(policy, tmp_path / "policy.onnx")
    assert path.stat().st_size > 0 and not (tmp_path / "policy.onnx.data").exists()  # one self-contained file
    import onnx

    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["actions"]
    obs = torch.randn(3, policy.obs_dim)  # batch 3: the batch dimension is dynamic
    expected = policy(TensorDict({"policy": obs}, batch_size=[3])).numpy()
    try:
        import onnxruntime

        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        got = session.run(None, {"obs": obs.numpy()})[0]
    except ImportError:
        from onnx.reference import ReferenceEvaluator

        got = ReferenceEvaluator(model).run(None, {"obs": obs.numpy()})[0]
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)


def test_export_onnx_missing_packages(policy, tmp_path, monkeypatch):
    from newton_go2.evaluate.play import export_onnx

    monkeypatch.setitem(sys.modules, "onnxscript", None)  # import fails as if not installed
    with pytest.raises(RuntimeError, match=r"^ONNX export needs .*: pip install onnx onnxscript$"):
        export_onnx(policy, tmp_path / "policy.onnx")
    assert not list(tmp_path.iterdir())


def test_cli_help_shows_examples():
    from click.testing import CliRunner

    from newton_go2.cli.play import play

    res = CliRunner().invoke(play, ["--help"])
    assert res.exit_code == 0
    assert "Examples:" in res.output and "newton-go2 play --checkpoint" in res.output
    for option in ("--task", "--steps", "--level", "--out", "--gif / --no-gif", "--export", "--quiet"):
        assert option in res.output


def test_cli_play(checkpoint, tmp_path):
    from click.testing import CliRunner

    from newton_go2.cli.play import play

    out = tmp_path / "out"
    args = ["--checkpoint", str(checkpoint), "--task", "A1", "--steps", "4", "--out", str(out), "--export", "jit"]
    res = CliRunner().invoke(play, args)
    assert res.exit_code == 0, res.output
    assert {p.name for p in out.iterdir()} == {"rollout.usda", "rollout.gif", "policy.pt"}
    assert "wrote" in res.output and "A1: 4 steps" in res.output
    res = CliRunner().invoke(play, [*args[:-2], "--no-gif", "--quiet", "--out", str(tmp_path / "q")])
    assert res.exit_code == 0 and res.output == ""
    assert {p.name for p in (tmp_path / "q").iterdir()} == {"rollout.usda"}


def test_cli_bad_input(checkpoint, tmp_path):
    from click.testing import CliRunner

    from newton_go2.cli.play import play

    def run(*args):
        res = CliRunner().invoke(play, list(args))
        assert res.exit_code == 2, res.output
        return res.output.strip().splitlines()[-1]

    assert "unknown task 'Z9'" in run("--checkpoint", str(checkpoint), "--task", "Z9")
    assert "does not exist" in run("--checkpoint", str(tmp_path / "nope.pt"))
    assert "level=3" in run("--checkpoint", str(checkpoint), "--level", "3", "--out", str(tmp_path / "o"))
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    assert "cannot load checkpoint" in run("--checkpoint", str(garbage))
    assert "no model_<iteration>.pt" in run("--checkpoint", str(tmp_path))
    assert "is not one of" in run("--checkpoint", str(checkpoint), "--export", "tflite")
