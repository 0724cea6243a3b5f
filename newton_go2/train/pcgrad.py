"""PCGrad for multi-task PPO (Yu et al., 2020, "Gradient Surgery for Multi-Task Learning").

The PPO loss of a mini-batch is split by task (the env's ``task`` observation group holds each
sample's task slot). Each task's gradient is projected onto the normal plane of every other task's
gradient it conflicts with (negative inner product), in a random order, and the projected
gradients are summed. With one task this is plain PPO.
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO
from torch import nn


def pcgrad(grads: list[torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
    """Sum of the task gradients (flat, same shape) after removing pairwise conflicts."""
    projected = [g.clone() for g in grads]
    for i, g_i in enumerate(projected):
        order = torch.randperm(len(grads), generator=generator).tolist()
        for j in order:
            if j == i:
                continue
            g_j = grads[j]
            dot = torch.dot(g_i, g_j)
            if dot < 0:
                g_i -= dot / (g_j.dot(g_j) + 1e-20) * g_j
    return torch.stack(projected).sum(0)


class PCGradPPO(PPO):
    """rsl-rl PPO whose update resolves gradient conflicts between tasks (MLP models, no RND/symmetry)."""

    def update(self) -> dict[str, float]:
        if self.actor.is_recurrent or self.rnd or self.symmetry:
            raise ValueError("PCGradPPO supports feed-forward actor/critic without RND or symmetry")
        params = [p for p in [*self.actor.parameters(), *self.critic.parameters()] if p.requires_grad]
        gen = torch.Generator().manual_seed(0)
        totals = {"value": 0.0, "surrogate": 0.0, "entropy": 0.0, "conflicts": 0.0}
        batches = 0
        for batch in self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs):
            self.actor(batch.observations, stochastic_output=True)
            log_prob = self.actor.get_output_log_prob(batch.actions)
            values = self.critic(batch.observations)
            entropy = self.actor.output_entropy
            self._adapt_learning_rate(batch)

            # per-sample PPO loss (clipped surrogate + clipped value - entropy bonus)
            adv = torch.squeeze(batch.advantages)
            ratio = torch.exp(log_prob - torch.squeeze(batch.old_actions_log_prob))
            surrogate = torch.max(-adv * ratio, -adv * ratio.clamp(1.0 - self.clip_param, 1.0 + self.clip_param))
            v_clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
            value = torch.max((values - batch.returns).pow(2), (v_clipped - batch.returns).pow(2)).squeeze(-1)
            per_sample = surrogate + self.value_loss_coef * value - self.entropy_coef * entropy

            task = batch.observations["task"].squeeze(-1).long()
            grads = []
            for k in torch.unique(task).tolist():
                mask = task == k
                # weight each task by its share of the batch, so one task gives the plain PPO gradient
                loss_k = per_sample[mask].sum() / per_sample.numel()
                g = torch.autograd.grad(loss_k, params, retain_graph=True, allow_unused=True)
                grads.append(torch.cat([(x if x is not None else torch.zeros_like(p)).flatten() for x, p in zip(g, params)]))
            if len(grads) > 1:
                flat = torch.stack(grads)
                gram = flat @ flat.T
                totals["conflicts"] += float((gram < 0).sum() / 2)
            combined = pcgrad(grads, gen) if len(grads) > 1 else grads[0]
            offset = 0
            for p in params:
                n = p.numel()
                p.grad = combined[offset : offset + n].view_as(p).clone()
                offset += n
            if self.is_multi_gpu:
                self.reduce_parameters()
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()
            totals["value"] += value.mean().item()
            totals["surrogate"] += surrogate.mean().item()
            totals["entropy"] += entropy.mean().item()
            batches += 1
        self.storage.clear()
        return {k: v / max(batches, 1) for k, v in totals.items()}

    def _adapt_learning_rate(self, batch) -> None:
        """The adaptive KL schedule of PPO (unchanged), for specialists run with PCGrad."""
        if self.desired_kl is None or self.schedule != "adaptive":
            return
        with torch.inference_mode():
            kl = self.actor.get_kl_divergence(batch.old_distribution_params, self.actor.output_distribution_params)
            kl_mean = torch.mean(kl)
            if self.is_multi_gpu:
                torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                kl_mean /= self.gpu_world_size
            if kl_mean > self.desired_kl * 2.0:
                self.learning_rate = max(1e-5, self.learning_rate / 1.5)
            elif self.desired_kl / 2.0 > kl_mean > 0.0:
                self.learning_rate = min(1e-2, self.learning_rate * 1.5)
            if self.is_multi_gpu:
                lr = torch.tensor(self.learning_rate, device=self.device)
                torch.distributed.broadcast(lr, src=0)
                self.learning_rate = lr.item()
            for group in self.optimizer.param_groups:
                group["lr"] = self.learning_rate
