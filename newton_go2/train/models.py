"""A multi-task actor that infers its terrain: a small classifier reads the height scan (and, when
the env gives one, the ``history`` group: the last few steps of proprioception) and its class
probabilities join the observation, in place of the conditioned policy's given one-hot.

The classifier is trained by cross-entropy against the env's ``terrain`` group (the true terrain id,
used only as a training label, never as an input) through ``aux_loss``; its probabilities are
detached before they reach the policy, so PPO does not bend the classifier.
"""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict
from torch import nn

from newton_go2.kernels.terms import NUM_TERRAIN_IDS, obs_slice


class TerrainInferenceModel(MLPModel):
    """MLPModel over [observation, p(terrain | height scan)]; ``p`` from ``classifier``."""

    NUM_TERRAINS = NUM_TERRAIN_IDS
    SCAN = obs_slice("height_scan", conditioned=False)

    def __init__(self, obs, obs_groups, obs_set, output_dim, classifier_dims=(128, 64), **kwargs):
        super().__init__(obs, obs_groups, obs_set, output_dim, **kwargs)
        self.history_dim = int(obs["history"].shape[-1]) if "history" in obs.keys() else 0
        dims = [self.SCAN.stop - self.SCAN.start + self.history_dim, *classifier_dims]
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ELU()]
        self.classifier = nn.Sequential(*layers, nn.Linear(dims[-1], self.NUM_TERRAINS))

    def _get_latent_dim(self) -> int:
        return self.obs_dim + self.NUM_TERRAINS

    def terrain_logits(self, obs: TensorDict) -> torch.Tensor:
        x = obs["policy"][..., self.SCAN]
        if self.history_dim:
            x = torch.cat([x, obs["history"]], dim=-1)
        return self.classifier(x)

    def get_latent(self, obs, masks=None, hidden_state=None) -> torch.Tensor:
        latent = super().get_latent(obs, masks, hidden_state)
        probs = torch.softmax(self.terrain_logits(obs), dim=-1).detach()
        return torch.cat([latent, probs], dim=-1)

    def aux_loss(self, obs: TensorDict) -> torch.Tensor:
        """Cross-entropy of the terrain classifier against the true terrain id."""
        return nn.functional.cross_entropy(self.terrain_logits(obs), obs["terrain"].squeeze(-1).long())

    def as_jit(self):
        raise NotImplementedError("TorchScript export of the terrain-inference actor is not supported yet")

    def as_onnx(self, verbose: bool):
        raise NotImplementedError("ONNX export of the terrain-inference actor is not supported yet")
