"""PCGrad: conflicting gradients are projected, agreeing ones are untouched; CAGrad: the worst task
gains within a ball around the average gradient; one training iteration of the multi-task env with
--pcgrad / --cagrad runs and splits the loss by task."""

import json
import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from newton_go2 import tasks as T
from newton_go2.cli import main
from newton_go2.train.pcgrad import cagrad, pcgrad, pcgrad_orders, pcgrad_weights, surgery_shift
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


def test_surgery_shift_is_zero_without_conflict_and_the_step_moved_with_one():
    agree = torch.tensor([[1.0, 2.0], [0.5, 0.1]])
    conflict = torch.tensor([[1.0, 0.0], [-1.0, 1.0]])
    orders = pcgrad_orders(2, torch.Generator().manual_seed(0))
    for g, moved in ((agree, False), (conflict, True)):
        gram = g @ g.T
        w = pcgrad_weights(gram.double(), orders).float()
        expected = (w @ g - g.sum(0)).norm() / g.sum(0).norm()  # read from the D-sized vectors
        shift = surgery_shift(gram, w)
        assert torch.isclose(shift, expected, atol=1e-6)
        assert (shift > 0.1) == moved


def test_pcgrad_on_the_gram_matrix_is_the_sequential_projection():
    """PCGrad computed on the K x K Gram matrix (all tasks at once) equals Yu et al.'s loop over
    D-sized vectors, task by task in its random order, on the same draws; a zero row (a task
    absent from the mini-batch) changes nothing."""
    g = [torch.randn(50, generator=torch.Generator().manual_seed(k)) - 0.3 * k for k in range(5)]
    expect = []
    gen = torch.Generator().manual_seed(3)
    for i in range(5):
        p = g[i].clone()
        for j in torch.randperm(5, generator=gen).tolist():
            if j != i:
                p -= min(float(p @ g[j]), 0.0) / float(g[j] @ g[j]) * g[j]
        expect.append(p)
    out = pcgrad(g, torch.Generator().manual_seed(3))
    assert torch.allclose(out, torch.stack(expect).sum(0), atol=1e-5)
    assert not torch.allclose(out, sum(g), atol=1e-2)  # these five do conflict
    with_absent = pcgrad([*g[:2], torch.zeros(50), *g[2:4]], torch.Generator().manual_seed(3))
    assert torch.isfinite(with_absent).all()
    assert torch.allclose(pcgrad(g[:1]), g[0])


def test_task_gradients_come_from_one_batched_backward_pass():
    """_flat_jacobian's rows are the gradients of each task's share of the loss, as K passes give."""
    from newton_go2.train.pcgrad import _flat_grad, _flat_jacobian

    net = torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.ELU(), torch.nn.Linear(16, 2))
    unused = torch.nn.Parameter(torch.zeros(3))
    params = [*net.parameters(), unused]
    x, task = torch.randn(40, 6), torch.arange(40) % 3
    per_sample = net(x).pow(2).sum(-1)
    losses = (task == torch.arange(4)[:, None]).float() @ per_sample / 40  # slot 3: absent
    jac = _flat_jacobian(losses, params)
    assert jac.shape == (4, sum(p.numel() for p in params))
    for k in range(3):
        assert torch.allclose(jac[k], _flat_grad(per_sample[task == k].sum() / 40, params), atol=1e-6)
    assert (jac[3] == 0).all() and (jac[:, -3:] == 0).all()
    assert torch.allclose(jac.sum(0), _flat_grad(per_sample.mean(), params), atol=1e-6)


def test_cagrad_without_radius_is_the_plain_sum():
    g = [torch.randn(30, generator=torch.Generator().manual_seed(k)) for k in range(4)]
    assert torch.allclose(cagrad(g, c=0.0), sum(g))


def test_cagrad_helps_the_worst_task_within_its_ball():
    g1, g2 = torch.tensor([1.0, 0.0]), torch.tensor([-1.0, 1.0])
    c, k = 0.4, 2
    d = cagrad([g1, g2], c)
    plain = g1 + g2
    assert min(g1 @ d, g2 @ d) > min(g1 @ plain, g2 @ plain) + 0.3  # 0.34 vs 0.0
    g0 = plain / k
    move = d * (1 + c * c) / k - g0
    assert move.norm() <= c * g0.norm() + 1e-4  # never farther than c |g0| from the average
    # the task weights are the objective's minimiser: a brute-force search over the simplex agrees
    gram = torch.stack([g1, g2]) @ torch.stack([g1, g2]).T
    radius = c * math.sqrt(float(gram.mean()))
    ws = np.linspace(0, 1, 10001)
    obj = [w * (gram[0] @ torch.tensor([0.5, 0.5])) + (1 - w) * (gram[1] @ torch.tensor([0.5, 0.5]))
           + radius * torch.sqrt(w * w * gram[0, 0] + 2 * w * (1 - w) * gram[0, 1] + (1 - w) ** 2 * gram[1, 1])
           for w in ws]  # fmt: skip
    w = float(ws[int(np.argmin([float(o) for o in obj]))])
    g_w = w * g1 + (1 - w) * g2
    expect = k * (g0 + radius / g_w.norm() * g_w) / (1 + c * c)
    assert torch.allclose(d, expect, atol=2e-3)


def test_pcgrad_and_cagrad_are_alternatives():
    result = CliRunner().invoke(main, ["train", "--task", "MTL", "--pcgrad", "--cagrad", "--max-iterations", "1"])
    assert result.exit_code == 2 and "--pcgrad and --cagrad are alternatives" in result.output


def test_multitask_training_with_cagrad(tmp_path):
    result = train("MTL", 8, 1, device="cpu", log_root=tmp_path, cagrad=True, echo=lambda *a, **k: None,
                   env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}})  # fmt: skip
    cfg = __import__("json").loads((result.run_dir / "config.json").read_text())
    assert cfg["ppo"]["algorithm"]["surgery"] == "cagrad"
    assert load_checkpoint(result.checkpoint)["iter"] == 0


def test_multitask_training_with_pcgrad(tmp_path):
    result = train("MTL", 8, 1, device="cpu", log_root=tmp_path, pcgrad=True, echo=lambda *a, **k: None,
                   env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}})  # fmt: skip
    ckpt = load_checkpoint(result.checkpoint)
    assert ckpt["iter"] == 0
    rows = (result.run_dir / "progress.jsonl").read_text().splitlines()
    assert '"loss/conflicts"' in rows[0] and '"loss/surgery_shift"' in rows[0]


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
    cli = CliRunner().invoke(main, ["eval", "--checkpoint", str(result.checkpoint), "--task", "A1", "--episodes", "2",
                                    "--episode-length-s", "0.1", "--out", str(tmp_path / "eval")])  # fmt: skip
    assert cli.exit_code == 0, cli.output
    assert f"terrain named {json.loads(next((tmp_path / 'eval').glob('*/A1.json')).read_text())['summary']['terrain_accuracy']:.3f}" in cli.output
    named = out["terrain_inference"]["named_share"]
    assert out["terrain_inference"]["terrain"] == "flat" and sum(named.values()) == pytest.approx(1.0)
    assert out["summary"]["terrain_accuracy"] == named["flat"]
    # the evaluation reads what the classifier says: made to say "rough" (or "flat") on every step,
    # it is wrong (right) on every step of flat ground
    last = policy.actor.classifier[-1]
    with torch.no_grad():
        last.weight.zero_()
        for said, accuracy in (("rough", 0.0), ("flat", 1.0)):
            last.bias.copy_(torch.tensor([10.0 if t == said else 0.0 for t in T.TERRAIN_IDS]))
            out = evaluate(policy, "A1", episodes=2, num_envs=2, task_cfg_overrides={"episode_length_s": 0.1})
            assert out["summary"]["terrain_accuracy"] == accuracy and out["terrain_inference"]["named_share"][said] == 1.0
            assert out["terrain_inference"]["accuracy_by_level"] == {"0": accuracy}  # the plane: one row
    # by level, on rough ground of two rows with one env on each: made to say "rough" for env 0
    # (level 0) and "flat" for env 1 (level 1), it is right on level 0 alone
    class SaysByEnv(torch.nn.Module):
        def forward(self, x):
            said = torch.zeros(x.shape[0], len(T.TERRAIN_IDS))
            said[0, T.TERRAIN_IDS.index("rough")] = said[1, T.TERRAIN_IDS.index("flat")] = 10.0
            return said

    policy.actor.classifier = SaysByEnv()
    out = evaluate(policy, "B1", episodes=2, num_envs=2, env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}},
                   task_cfg_overrides={"episode_length_s": 0.1})  # fmt: skip
    assert out["env_levels"] == [0, 1] and out["terrain_inference"]["accuracy_by_level"] == {"0": 1.0, "1": 0.0}
    assert 0.0 < out["summary"]["terrain_accuracy"] < 1.0
