"""PCGrad: conflicting gradients are projected, agreeing ones are untouched; one training iteration
of the multi-task env with --pcgrad runs and splits the loss by task."""

import torch

from newton_go2.train.pcgrad import pcgrad
from newton_go2.train.run import load_checkpoint, train


def test_conflicting_gradients_are_projected():
    g1, g2 = torch.tensor([1.0, 0.0]), torch.tensor([-1.0, 1.0])
    out = pcgrad([g1, g2])
    # g1 loses its component along g2 and vice versa (the closed form for two tasks)
    p1 = g1 - (g1 @ g2) / (g2 @ g2) * g2
    p2 = g2 - (g2 @ g1) / (g1 @ g1) * g1
    assert torch.allclose(out, p1 + p2)
    assert (p1 @ g2).abs() < 1e-6 and (p2 @ g1).abs() < 1e-6


def test_agreeing_gradients_are_summed_unchanged():
    g1, g2 = torch.tensor([1.0, 2.0]), torch.tensor([0.5, 0.1])
    assert torch.allclose(pcgrad([g1, g2]), g1 + g2)


def test_multitask_training_with_pcgrad(tmp_path):
    result = train("MTL", 8, 1, device="cpu", log_root=tmp_path, pcgrad=True, echo=lambda *a, **k: None,
                   env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}})  # fmt: skip
    ckpt = load_checkpoint(result.checkpoint)
    assert ckpt["iter"] == 0
    rows = (result.run_dir / "progress.jsonl").read_text().splitlines()
    assert '"loss/conflicts"' in rows[0]


def test_terrain_inference_policy_trains_its_classifier(tmp_path):
    from tensordict import TensorDict

    from newton_go2.train.models import TerrainInferenceModel
    from newton_go2.train.policy import load_policy

    result = train("MTL-infer", 8, 2, device="cpu", log_root=tmp_path, echo=lambda *a, **k: None,
                   env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}})  # fmt: skip
    rows = [__import__("json").loads(line) for line in (result.run_dir / "progress.jsonl").read_text().splitlines()]
    assert all(r["loss/aux"] > 0 for r in rows)  # the classifier's cross-entropy is optimised
    policy = load_policy(result.checkpoint)
    assert isinstance(policy.actor, TerrainInferenceModel) and policy.obs_dim == 235
    assert policy.history_len == 5 and policy.actor.history_dim == 5 * 45  # scan + 0.1 s of proprioception
    assert policy.actor.classifier[0].in_features == 187 + 225
    obs = TensorDict({"policy": torch.zeros(3, 235), "history": torch.zeros(3, 225)}, batch_size=[3])
    assert policy(obs).shape == (3, 12)  # inference needs no terrain label
    ckpt = load_checkpoint(result.checkpoint)
    assert any(k.startswith("classifier.") for k in ckpt["actor_state_dict"])
    assert ckpt["critic_state_dict"]["mlp.0.weight"].shape[1] == 239  # the critic sees the terrain one-hot
    assert ckpt["actor_state_dict"]["mlp.0.weight"].shape[1] == 235 + 4  # the actor: 235 + p(terrain | scan, history)
    # evaluation builds the history group for it on any task
    from newton_go2.evaluate.evaluator import evaluate

    out = evaluate(result.checkpoint, "A1", episodes=2, num_envs=2, task_cfg_overrides={"episode_length_s": 0.1})
    assert out["summary"]["n_episodes"] == 2
