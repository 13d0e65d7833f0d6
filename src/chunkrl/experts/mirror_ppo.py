"""PPO with a mirror-symmetry loss (Yu, Turk & Liu, "Learning Symmetric and Low-Energy
Locomotion", SIGGRAPH 2018).

Why: our humanoid expert (sessions 1-8, training/humanoid-allsteps) settled from its first
5M steps on a gallop that lands the right foot first on every stone (283 of 284 arrivals at
level 5, 40 episodes, session 8) and falls mostly to its right. A left-right symmetric body
on a left-right symmetric task has a mirror image of every good gait; the loss

    L_mirror = E_s || mu(s) - M_a(mu(M_o(s))) ||^2     (mu: the policy's mean action)

asks the policy to act at the mirrored state as the mirror image of what it does here, which
in Yu et al. gave symmetric, alternating gaits where plain PPO found asymmetric ones. It is
added to PPO's loss with weight ``mirror_coef`` (theirs: 4) on every minibatch; the
maps M_o, M_a are the task's (envs/humanoid_stones/mirror.py).

With ``mirror_coef = 0`` :meth:`MirrorPPO.train` is SB3's PPO update step for step (the
test compares parameters after an update with SB3's).
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance


class MirrorPPO(PPO):
    """SB3 PPO whose update adds ``mirror_coef`` x the mirror-symmetry loss of the mean action.

    ``mirror`` (an object with ``obs`` and ``act`` maps on torch tensors) is set at run time,
    not saved: the maps are facts of the task, rebuilt from its model on load.
    """

    mirror_coef: float = 0.0
    mirror_fraction: float = 1.0
    """Share of each minibatch (its first rows) the mirror loss is evaluated on; run-time, like ``mirror``."""
    mirror = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "mirror", "mirror_fraction"]

    def mean_actions(self, obs: torch.Tensor) -> torch.Tensor:
        """The Gaussian's mean action (tanh-bounded for the ALLSTEPS actor), with gradients."""
        features = self.policy.extract_features(obs, self.policy.pi_features_extractor)
        return self.policy.action_net(self.policy.mlp_extractor.forward_actor(features))

    def mirror_loss(self, obs: torch.Tensor, mu: torch.Tensor | None = None) -> torch.Tensor:
        """E || mu(s) - M_a(mu(M_o(s))) ||^2 over the batch (sum over action dims); ``mu``: the
        mean actions at ``obs`` if already computed (the update has them from its forward pass)."""
        if mu is None:
            both = self.mean_actions(torch.cat([obs, self.mirror.obs(obs)]))
            mu, mu_mirrored = both[:len(obs)], both[len(obs):]
        else:
            mu_mirrored = self.mean_actions(self.mirror.obs(obs))
        return ((mu - self.mirror.act(mu_mirrored)) ** 2).sum(dim=1).mean()

    def evaluate_with_mean(self, obs: torch.Tensor, actions: torch.Tensor):
        """``policy.evaluate_actions`` (values, log-probs, entropy) plus the mean actions, from one
        forward pass: the mirror loss then costs one more actor pass (on the mirrored batch), not two.
        Measured, humanoid (40k samples per update), two trainers sharing the machine: 24.7 s per
        update with the mean recomputed on both batches, 12.7 s this way, plain PPO 8.1-10.6 s."""
        p = self.policy
        features = p.extract_features(obs)
        if p.share_features_extractor:
            latent_pi, latent_vf = p.mlp_extractor(features)
        else:
            latent_pi = p.mlp_extractor.forward_actor(features[0])
            latent_vf = p.mlp_extractor.forward_critic(features[1])
        dist = p._get_action_dist_from_latent(latent_pi)
        return p.value_net(latent_vf), dist.log_prob(actions), dist.entropy(), dist.distribution.mean

    def train(self) -> None:
        if self.mirror_coef > 0 and self.mirror is None:
            raise RuntimeError("MirrorPPO.mirror_coef > 0 needs the task's mirror maps (set model.mirror)")
        if self.mirror_coef > 0 and self.use_sde:
            raise RuntimeError("MirrorPPO's mirror loss needs a plain Gaussian policy (use_sde=False)")
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)
        clip_range_vf = None if self.clip_range_vf is None else self.clip_range_vf(self._current_progress_remaining)
        logs = {k: [] for k in ("entropy_loss", "policy_gradient_loss", "value_loss", "clip_fraction", "mirror_loss")}
        continue_training = True
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for batch in self.rollout_buffer.get(self.batch_size):
                actions = batch.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = actions.long().flatten()
                if self.mirror_coef > 0:
                    values, log_prob, entropy, mu = self.evaluate_with_mean(batch.observations, actions)
                else:  # SB3's own call: with no mirror term the update is SB3's, step for step
                    values, log_prob, entropy = self.policy.evaluate_actions(batch.observations, actions)
                values = values.flatten()
                advantages = batch.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                # PPO's clipped surrogate (Schulman et al. 2017, Eq. 7)
                ratio = torch.exp(log_prob - batch.old_log_prob)
                policy_loss = -torch.min(advantages * ratio,
                                         advantages * torch.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
                logs["policy_gradient_loss"].append(policy_loss.item())
                logs["clip_fraction"].append(torch.mean((torch.abs(ratio - 1) > clip_range).float()).item())
                values_pred = values if clip_range_vf is None else batch.old_values + torch.clamp(
                    values - batch.old_values, -clip_range_vf, clip_range_vf)
                value_loss = torch.nn.functional.mse_loss(batch.returns, values_pred)
                logs["value_loss"].append(value_loss.item())
                entropy_loss = torch.mean(log_prob) if entropy is None else -torch.mean(entropy)
                logs["entropy_loss"].append(entropy_loss.item())
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                if self.mirror_coef > 0:
                    # SB3's minibatches are random draws from the roll-out: the first k rows are one too
                    k = max(1, round(self.mirror_fraction * len(mu)))
                    mirror_loss = self.mirror_loss(batch.observations[:k], mu[:k])
                    logs["mirror_loss"].append(mirror_loss.item())
                    loss = loss + self.mirror_coef * mirror_loss
                with torch.no_grad():  # SB3's early stop on the approximate KL (k3 estimator)
                    log_ratio = log_prob - batch.old_log_prob
                    approx_kl = torch.mean((torch.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl)
                if self.target_kl is not None and approx_kl > 1.5 * self.target_kl:
                    continue_training = False
                    break
                self.policy.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break
        for k, v in logs.items():
            if v:
                self.logger.record(f"train/{k}", float(np.mean(v)))
        self.logger.record("train/approx_kl", float(np.mean(approx_kl_divs)) if approx_kl_divs else float("nan"))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance",
                           explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", torch.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
