"""Multi-task PPO: gradient-conflict handling between tasks, PCGrad (Yu et al., 2020, "Gradient
Surgery for Multi-Task Learning") or CAGrad (Liu et al., 2021, "Conflict-Averse Gradient Descent
for Multi-task Learning"), and auxiliary model losses.

With a ``surgery`` the PPO loss of a mini-batch is split by task (the env's ``task`` observation
group holds each sample's task slot), each task's loss weighted by its share of the batch, so the
task gradients sum to the plain PPO gradient. PCGrad projects each task's gradient onto the normal
plane of every other task's gradient it conflicts with (negative inner product), in a random order,
and sums the projections. CAGrad moves from the average gradient, within a ball of radius c times
its norm, towards the direction that most helps the task that gains least. With one task both are
plain PPO. An actor with an ``aux_loss`` (e.g. the terrain classifier of ``train.models``) adds
``aux_coef`` times it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from rsl_rl.algorithms import PPO
from torch import nn

SURGERIES = ("none", "pcgrad", "cagrad")
CAGRAD_C = 0.4  # radius of CAGrad's ball around the average gradient, in units of its norm


def pcgrad_weights(gram: torch.Tensor, orders: torch.Tensor) -> torch.Tensor:
    """PCGrad from the K x K Gram matrix of the task gradients: weights c with c @ G the summed
    projected gradients. orders[i] is the order in which task i meets the others. Each projected
    P_i stays a combination A[i] @ G of the raw gradients, so P_i . g_j = (A @ gram)[i, j]: no
    D-sized vector is touched, and every task steps at once (P_i depends on the raw g_j only)."""
    k = gram.shape[0]
    a = torch.eye(k, dtype=gram.dtype, device=gram.device)
    rows = torch.arange(k, device=gram.device)
    sq_norm = gram.diagonal() + 1e-20
    for m in range(k):
        j = orders[:, m]
        dot = (a @ gram)[rows, j]
        # only a conflict (negative inner product) is projected out, and never a task onto itself;
        # masks instead of branches keep it on the device (no host sync)
        coef = dot.clamp(max=0.0) / sq_norm[j] * (j != rows)
        a.index_put_((rows, j), -coef, accumulate=True)
    return a.sum(0)


def surgery_shift(gram: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """How far a surgery moved the step: |(w - 1) @ G| / |1 @ G| for the update w @ G against the
    plain sum of the task gradients, from the Gram matrix alone (0: the plain PPO step)."""
    d = weights.to(gram.dtype) - 1.0
    return (d @ gram @ d).clamp(min=0.0).sqrt() / gram.sum().clamp(min=1e-20).sqrt()  # |1 @ G|^2 = sum of G


def pcgrad_orders(k: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """A random order of the K tasks for each task (rows), drawn task by task."""
    return torch.stack([torch.randperm(k, generator=generator) for _ in range(k)])


def pcgrad(grads: list[torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
    """Sum of the task gradients (flat, same shape) after removing pairwise conflicts."""
    g = torch.stack(grads)
    orders = pcgrad_orders(len(grads), generator).to(g.device)
    return pcgrad_weights((g @ g.T).double(), orders).to(g.dtype) @ g


def cagrad_weights(gram: np.ndarray, c: float = CAGRAD_C) -> np.ndarray:
    """CAGrad from the K x K Gram matrix of the task gradients: weights v with v @ G the update,
    scaled by K so that c = 0 gives their plain sum.

    The task weights w (on the simplex) minimise g_w . g0 + c |g0| |g_w|, with g0 the average
    gradient and g_w = sum_i w_i g_i; the update is (g0 + c |g0| / |g_w| g_w) / (1 + c^2). Every
    norm and inner product here is one of the Gram matrix's (SLSQP over K weights on the CPU).
    """
    from scipy.optimize import minimize

    k = gram.shape[0]
    mean_w = np.full(k, 1.0 / k)
    radius = c * math.sqrt(max(gram.mean(), 0.0))  # c |g0|, |g0|^2 = mean of the Gram matrix
    if radius == 0.0:
        return np.ones(k)

    def objective(w):
        return float(w @ gram @ mean_w + radius * math.sqrt(max(w @ gram @ w, 0.0) + 1e-20))

    res = minimize(objective, mean_w, bounds=[(0.0, 1.0)] * k, method="SLSQP",
                   constraints=({"type": "eq", "fun": lambda w: w.sum() - 1.0},))  # fmt: skip
    norm_w = math.sqrt(max(res.x @ gram @ res.x, 0.0))  # |g_w|
    return k * (mean_w + radius / (norm_w + 1e-20) * res.x) / (1.0 + c * c)


def cagrad(grads: list[torch.Tensor], c: float = CAGRAD_C) -> torch.Tensor:
    """CAGrad update (flat) from K task gradients (see ``cagrad_weights``)."""
    g = torch.stack(grads)
    weights = cagrad_weights((g @ g.T).double().cpu().numpy(), c)
    return torch.as_tensor(weights, dtype=g.dtype, device=g.device) @ g


def _flat_grad(loss: torch.Tensor, params: list) -> torch.Tensor:
    """d loss / d params as one flat vector (zeros for parameters the loss does not reach)."""
    grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    return torch.cat([(g if g is not None else torch.zeros_like(p)).flatten() for g, p in zip(grads, params)])


def _flat_jacobian(losses: torch.Tensor, params: list) -> torch.Tensor:
    """d losses[k] / d params, one flat row per loss, from one batched backward pass (the K task
    losses share the forward graph; K separate passes cost K times the kernel launches)."""
    eye = torch.eye(losses.numel(), dtype=losses.dtype, device=losses.device)
    grads = torch.autograd.grad(losses, params, grad_outputs=eye, retain_graph=True, allow_unused=True,
                                is_grads_batched=True)  # fmt: skip
    return torch.cat([(g if g is not None else torch.zeros(len(eye), *p.shape, device=p.device)).flatten(1)
                      for g, p in zip(grads, params)], dim=1)  # fmt: skip


class MultiTaskPPO(PPO):
    """rsl-rl PPO whose update can resolve gradient conflicts between tasks and add the actor's
    auxiliary loss (feed-forward models, no RND/symmetry)."""

    def __init__(self, *args, surgery: str = "pcgrad", aux_coef: float = 1.0, **kwargs):
        super().__init__(*args, **kwargs)
        if surgery not in SURGERIES:
            raise ValueError(f"unknown gradient surgery {surgery!r}; allowed: {', '.join(SURGERIES)}")
        self.surgery, self.aux_coef = surgery, aux_coef

    def update(self) -> dict[str, float]:
        if self.actor.is_recurrent or self.rnd or self.symmetry:
            raise ValueError("MultiTaskPPO supports feed-forward actor/critic without RND or symmetry")
        params = [p for p in [*self.actor.parameters(), *self.critic.parameters()] if p.requires_grad]
        if self.surgery != "none":
            # task slots and PCGrad's orders for the whole update, read and sent once (no host sync
            # per mini-batch); the orders repeat every update, as they did when drawn per mini-batch
            num_tasks = int(self.storage.observations["task"].max()) + 1
            slots = torch.arange(num_tasks, device=self.device)
        if self.surgery == "pcgrad":
            gen = torch.Generator().manual_seed(0)
            n = self.num_learning_epochs * self.num_mini_batches
            orders = torch.stack([pcgrad_orders(num_tasks, gen) for _ in range(n)]).to(self.device)
        # summed on the device and read once after the update (no .item() per mini-batch)
        # conflicts: task pairs a mini-batch with a negative inner product; surgery_shift: how far
        # the surgery moved the step from plain PPO's (both 0 without a surgery)
        terms = ("value", "surrogate", "entropy", "conflicts", "surgery_shift", "aux")
        totals = {k: torch.zeros((), device=self.device) for k in terms}
        aux_fn = getattr(self.actor, "aux_loss", None)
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
            if self.surgery != "none":
                # each task weighted by its share of the batch: the sum is the plain PPO loss; a
                # task absent from the mini-batch has a zero row, which PCGrad never projects onto
                in_task = (task == slots[:, None]).to(per_sample.dtype)  # (K, batch) one-hot rows
                task_losses = in_task @ per_sample / per_sample.numel()
                grads = _flat_jacobian(task_losses, params)
                gram = grads @ grads.T
                totals["conflicts"] += (gram < 0).sum() / 2
                if self.surgery == "pcgrad":
                    weights = pcgrad_weights(gram.double(), orders[batches]).to(grads.dtype)
                else:  # CAGrad weighs the tasks present; its solve reads the Gram matrix on the host
                    host = torch.cat([gram.flatten(), in_task.sum(1)]).double().cpu().numpy()  # one transfer
                    gram_host, present = host[:-num_tasks].reshape(num_tasks, -1), np.flatnonzero(host[-num_tasks:])
                    weights = np.zeros(num_tasks)  # one task alone: plain PPO
                    weights[present] = cagrad_weights(gram_host[np.ix_(present, present)]) if len(present) > 1 else 1.0
                    weights = torch.as_tensor(weights, dtype=grads.dtype, device=grads.device)
                combined = weights @ grads
                totals["surgery_shift"] += surgery_shift(gram, weights)
            else:
                combined = _flat_grad(per_sample.mean(), params)
            if aux_fn is not None:  # shared by all tasks: added after the surgery
                aux = aux_fn(batch.observations)
                combined = combined + _flat_grad(self.aux_coef * aux, params)
                totals["aux"] += aux.detach()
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
            totals["value"] += value.detach().mean()
            totals["surrogate"] += surrogate.detach().mean()
            totals["entropy"] += entropy.detach().mean()
            batches += 1
        self.storage.clear()
        return {k: float(v) / max(batches, 1) for k, v in totals.items()}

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


PCGradPPO = MultiTaskPPO  # the --pcgrad algorithm (surgery="pcgrad" is the default)
