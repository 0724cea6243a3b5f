"""A multi-task actor that infers its terrain: a small classifier reads the height scan (and, when
the env gives one, the ``history`` group: the last few steps of proprioception) and its class
probabilities join the observation, in place of the conditioned policy's given one-hot.

The classifier is trained by cross-entropy against the env's ``terrain`` group (the true terrain id,
used only as a training label, never as an input) through ``aux_loss``; its probabilities are
detached before they reach the policy, so PPO does not bend the classifier.
"""

from __future__ import annotations

import copy
from typing import Optional

import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict
from torch import nn

from newton_go2.kernels.terms import NUM_TERRAIN_IDS, obs_slice


def classifier_features(policy_obs: torch.Tensor, history: Optional[torch.Tensor], scan_start: int,
                        scan_stop: int) -> torch.Tensor:
    """The classifier's input: the raw height scan of the policy observation, then the history group
    if there is one (the actor and its TorchScript / ONNX export both call this)."""
    scan = policy_obs[..., scan_start:scan_stop]
    return scan if history is None else torch.cat([scan, history], dim=-1)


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
        history = obs["history"] if self.history_dim else None
        return self.classifier(classifier_features(obs["policy"], history, self.SCAN.start, self.SCAN.stop))

    def get_latent(self, obs, masks=None, hidden_state=None) -> torch.Tensor:
        latent = super().get_latent(obs, masks, hidden_state)
        probs = torch.softmax(self.terrain_logits(obs), dim=-1).detach()
        return torch.cat([latent, probs], dim=-1)

    def aux_loss(self, obs: TensorDict) -> torch.Tensor:
        """Cross-entropy of the terrain classifier against the true terrain id."""
        return nn.functional.cross_entropy(self.terrain_logits(obs), obs["terrain"].squeeze(-1).long())

    def as_jit(self) -> nn.Module:
        return _ExportTerrainInference(self)

    def as_onnx(self) -> nn.Module:
        return _ExportTerrainInference(self)


class _ExportTerrainInference(nn.Module):
    """The deterministic actor with its classifier, for TorchScript and ONNX: one input ``obs``
    (batch, obs_dim + history_dim), the policy observation followed by the ``history`` group (as the
    env's groups are, newest step first), so a deployment feeds one vector as for the plain actor."""

    __jit_unused_properties__ = ["input_names", "output_names"]

    def __init__(self, model: TerrainInferenceModel) -> None:
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.mlp = copy.deepcopy(model.mlp)
        self.classifier = copy.deepcopy(model.classifier)
        dist = model.distribution
        self.deterministic_output = dist.as_deterministic_output_module() if dist is not None else nn.Identity()
        self.obs_dim, self.history_dim = int(model.obs_dim), int(model.history_dim)
        self.scan_start, self.scan_stop = int(model.SCAN.start), int(model.SCAN.stop)
        self.input_size = self.obs_dim + self.history_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        obs = x[:, : self.obs_dim]
        history = x[:, self.obs_dim :] if self.history_dim > 0 else None
        features = classifier_features(obs, history, self.scan_start, self.scan_stop)
        probs = torch.softmax(self.classifier(features), dim=-1)
        latent = torch.cat([self.obs_normalizer(obs), probs], dim=-1)
        return self.deterministic_output(self.mlp(latent))

    @torch.jit.export
    def reset(self) -> None:  # no recurrent state (rsl-rl's exports have it too)
        pass

    def get_dummy_inputs(self) -> tuple[torch.Tensor]:
        return (torch.zeros(1, self.input_size),)

    @property
    def input_names(self) -> list[str]:
        return ["obs"]

    @property
    def output_names(self) -> list[str]:
        return ["actions"]
