"""Fine-tune a PPO expert's mean action toward searched passes of the climbs it fails (session 48).

Why: from a snapshot one stone before a big step up the walk failed, replays with independent noise
at the policy's own scale (std 0.045) passed 5 % of the time, from a passed one 98 %
(``scripts/climb_rescue.py``): the outcome is settled a stone ahead and PPO's per-step exploration
seldom flips it, so the update has little to learn from. A smooth offset found by the cross-entropy
method (``envs/humanoid_stones/rescue.py`` ``search``) does pass many of those climbs. This module
regresses the actor's mean onto those passes (behaviour cloning on the rescued steps), with the
expert's own mean on the states its walk visits as the anchor that keeps the rest of the walk, and
each rescued step's mirror image too (the expert was trained with the mirror-symmetry loss,
experts/mirror_ppo.py). Only the actor changes; the critic and the log-std are left as they were.

    loss = E_rescue ||mu(o) - a||^2 + anchor_weight * E_visited ||mu(o) - mu_0(o)||^2   (sum over joints)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class DistilConfig:
    updates: int = 2000
    """Adam steps."""
    batch: int = 512
    """Rescued steps and anchor steps per update (each)."""
    lr: float = 3e-5
    anchor_weight: float = 1.0
    """Weight of the anchor term (the expert's own mean on visited states)."""
    mirror: bool = True
    """Add each rescued step's mirror image (observation and action)."""
    seed: int = 0

    def __post_init__(self):
        if self.updates < 1 or self.batch < 1 or self.lr <= 0 or self.anchor_weight < 0:
            raise ValueError("updates and batch must be >= 1, lr > 0, anchor_weight >= 0")


def mean_action(policy, obs: torch.Tensor) -> torch.Tensor:
    """The actor's mean action (tanh-bounded for the ALLSTEPS actor), with gradients."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def actor_parameters(policy) -> list[torch.nn.Parameter]:
    """The parameters the mean action depends on (the actor trunk and head), not the critic's."""
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    if not policy.share_features_extractor:
        params += list(policy.pi_features_extractor.parameters())
    return params


def _mse(policy, obs: torch.Tensor, target: torch.Tensor, chunk: int = 8192) -> float:
    with torch.no_grad():
        return float(sum(((mean_action(policy, o) - t) ** 2).sum(dim=1).sum() for o, t in
                         zip(obs.split(chunk), target.split(chunk))) / max(len(obs), 1))


def distil(policy, rescue_obs: np.ndarray, rescue_actions: np.ndarray, anchor_obs: np.ndarray,
           anchor_actions: np.ndarray, cfg: DistilConfig, mirror=None) -> dict:
    """Fine-tune ``policy``'s actor in place. ``rescue_*``: (N, obs_dim) and (N, nu), the searched
    passes' steps; ``anchor_*``: (M, obs_dim) states the walk visits with the original mean action
    there. ``mirror``: the task's Mirror (needed when cfg.mirror). -> the losses before and after
    ({"rescue_mse", "anchor_mse"}: mean squared error summed over joints)."""
    if len(rescue_obs) == 0 or len(anchor_obs) == 0:
        raise ValueError("distil needs rescued steps and anchor steps")
    if len(rescue_obs) != len(rescue_actions) or len(anchor_obs) != len(anchor_actions):
        raise ValueError("observations and actions must have the same number of rows")
    if cfg.mirror:
        if mirror is None:
            raise ValueError("cfg.mirror needs the task's mirror maps")
        rescue_obs = np.concatenate([rescue_obs, mirror.obs(rescue_obs)])
        rescue_actions = np.concatenate([rescue_actions, mirror.act(rescue_actions)])
    r_obs, r_act, a_obs, a_act = (torch.as_tensor(x, dtype=torch.float32)
                                  for x in (rescue_obs, rescue_actions, anchor_obs, anchor_actions))
    before = {"rescue_mse": _mse(policy, r_obs, r_act), "anchor_mse": _mse(policy, a_obs, a_act)}
    policy.set_training_mode(False)  # no dropout / batch norm in these nets; keeps SB3's flag honest
    opt = torch.optim.Adam(actor_parameters(policy), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    for _ in range(cfg.updates):
        i = torch.randint(len(r_obs), (cfg.batch,), generator=gen)
        j = torch.randint(len(a_obs), (cfg.batch,), generator=gen)
        mu = mean_action(policy, torch.cat([r_obs[i], a_obs[j]]))
        loss = ((mu[:cfg.batch] - r_act[i]) ** 2).sum(dim=1).mean() \
            + cfg.anchor_weight * ((mu[cfg.batch:] - a_act[j]) ** 2).sum(dim=1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = {"rescue_mse": _mse(policy, r_obs, r_act), "anchor_mse": _mse(policy, a_obs, a_act)}
    return {"before": before, "after": after, "rescue_steps": len(r_obs), "anchor_steps": len(a_obs)}
