"""ALLSTEPS's actor as an SB3 policy (allsteps.md, "PPO used for the expert").

The ALLSTEPS actor is 5 x 256 with softsign on the first three hidden layers and ReLU on
the last two, and a tanh on the Gaussian mean so that the mean stays inside the action box;
log-std is state-independent (SB3's, initialised by ``log_std_init``). The critic is a
5 x 256 ReLU MLP (the thesis's size). SB3 checkpoints store this module's class path, so
keep the names.
"""

from __future__ import annotations

import torch
from stable_baselines3.common.policies import ActorCriticPolicy

SOFTSIGN_LAYERS = 3


class AllstepsExtractor(torch.nn.Module):
    """Actor trunk (softsign x 3, then ReLU) and critic trunk (ReLU), side by side.

    Attribute names follow SB3's MlpExtractor (policy_net, value_net, latent_dim_*), so SB3
    and ``export_networks`` treat it alike.
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        if not hidden:
            raise ValueError("AllstepsExtractor needs at least one hidden layer")

        def trunk(act):
            layers, last = [], obs_dim
            for i, width in enumerate(hidden):
                layers += [torch.nn.Linear(last, width), act(i)]
                last = width
            return torch.nn.Sequential(*layers)

        self.policy_net = trunk(lambda i: torch.nn.Softsign() if i < SOFTSIGN_LAYERS else torch.nn.ReLU())
        self.value_net = trunk(lambda i: torch.nn.ReLU())
        self.latent_dim_pi = self.latent_dim_vf = hidden[-1]
        self.critic_bf16 = False
        """Run the critic trunk's matmuls in bfloat16 (CPU autocast; weights, gradients and
        the output stay float32). A run-time setting (PPOExpertConfig.critic_bf16), not
        saved with the weights. Why the critic only: on this machine's AMX cores the
        humanoid's two 5 x 256 nets train 2.4x faster per minibatch of 1000 in bf16 (21.8 ->
        9.2 ms, 2 threads), but bf16 moves the actor's log-probabilities by 0.072 (std,
        action std 0.12), enough to push 1.1 % of PPO ratios past the clip range before
        any update; the critic's values move by 0.67 (std) against a spread of 15 and a
        fit residual of ~2.6 (explained variance 0.97). Measured in SB3's PPO update of the
        humanoid (2 threads): 26.2 -> 20.2 ms per minibatch (the actor's float32 backward
        is most of what is left); in the training log the update's median went 9.9 -> 9.3 s."""

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.policy_net(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self.policy_net(features)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        if not self.critic_bf16:
            return self.value_net(features)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            latent = self.value_net(features)
        return latent.float()


class AllstepsPolicy(ActorCriticPolicy):
    """SB3 actor-critic with :class:`AllstepsExtractor` and a tanh-bounded Gaussian mean."""

    def _build_mlp_extractor(self) -> None:
        hidden = self.net_arch["pi"] if isinstance(self.net_arch, dict) else self.net_arch
        self.mlp_extractor = AllstepsExtractor(self.features_dim, tuple(hidden))

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)  # the optimizer already holds action_net's weights; Tanh has none
        self.action_net = torch.nn.Sequential(self.action_net, torch.nn.Tanh())
