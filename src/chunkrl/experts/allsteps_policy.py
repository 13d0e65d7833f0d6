"""ALLSTEPS's actor as an SB3 policy (allsteps.md, "PPO used for the expert").

The ALLSTEPS actor is 5 x 256 with softsign on the first three hidden layers and ReLU on
the last two, and a tanh on the Gaussian mean so that the mean stays inside the action box;
log-std is state-independent (SB3's, initialised by ``log_std_init``). The critic is a
5 x 256 ReLU MLP (the thesis's size). SB3 checkpoints store this module's class path, so
keep the names.
"""

from __future__ import annotations

from pathlib import Path

import torch
from stable_baselines3.common.policies import ActorCriticPolicy

SOFTSIGN_LAYERS = 3


BF16_CPU_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})
"""Linux /proc/cpuinfo flags of the instructions that multiply bfloat16 in hardware."""


def cpuinfo_field(key: str, cpuinfo: Path = Path("/proc/cpuinfo")) -> str | None:
    """The first processor's ``key`` field in Linux's ``cpuinfo`` ("flags", "model name"); None
    where the file cannot be read or has no such field."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        name, _, value = line.partition(":")
        if name.strip() == key:
            return value.strip()
    return None


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> frozenset[str] | None:
    """The first processor's feature flags from ``cpuinfo``; None where the file is absent or has none."""
    flags = cpuinfo_field("flags", cpuinfo)
    return None if flags is None else frozenset(flags.split())


def native_bf16(flags: frozenset[str] | None = None) -> bool:
    """Whether this CPU multiplies bfloat16 in hardware (AVX512-BF16 or AMX) and oneDNN can use it.

    Without it torch emulates bf16 and the trunks get slower, not faster: on a 2-core AMD EPYC
    (Zen 1, AVX2 only) one forward + backward of both 5 x 256 trunks on a batch of 1000 took
    48.1 ms in float32 and 702.9 ms under bf16 autocast (14.6x slower; the humanoid's first
    PPO update ran > 5 min instead of ~8 s).

    oneDNN's own test is not enough: it says yes on any AVX-512 CPU, where it emulates bf16 with
    AVX-512 instructions. On an Intel Xeon at 2.0 GHz with AVX-512 but no AVX512-BF16 (sessions
    32-34) the humanoid's minibatch (both trunks, 1,250 actor rows with the mirror share, 1,000
    critic rows, forward + backward, 2 threads) took 148.6 ms under bf16 autocast and 58.6 ms in
    float32, and the PPO update 31-36 s per 40k steps. So the CPU's flags must list the bf16
    instructions too (``flags``: the CPU's, read from /proc/cpuinfo when None; where they cannot
    be read, float32).
    """
    flags = cpu_flags() if flags is None else flags
    if not flags or not (flags & BF16_CPU_FLAGS):
        return False
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # private oneDNN query gone in some torch build
        return False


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
        self.bf16 = False
        """Run both trunks' matmuls in bfloat16 (CPU autocast; weights, gradients, the action
        and value heads and the outputs stay float32). A run-time setting
        (PPOExpertConfig.bf16_trunks), not saved with the weights. Why it is sound for PPO:
        a row's bf16 result does not depend on the batch it is computed in (measured: batch
        100 at collection vs shuffled minibatches of 1000 in the update, 1 or 2 threads: max
        difference 0.0), so the log-probabilities stored at collection equal the update's at
        the start, and every PPO ratio starts at exactly 1 (against float32 log-probs bf16's
        shift, 0.072 std at action std 0.12, would have pushed 1.1 % of the ratios past the
        clip range before any step). The policy-gradient through the bf16 actor trunk points
        where float32's does (cosine 0.997, norm ratio 1.002 on a minibatch of 1000). The
        float32 networks (export, deterministic evaluation) act within ~0.002 of it.
        Speed, humanoid 5 x 256 nets, minibatch 1000, this machine's AMX cores: 21.8 -> 9.2
        ms per step of both nets (2 threads); critic only, in SB3's full update: 26.2 -> 20.2
        ms per minibatch."""

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def _run(self, trunk: torch.nn.Module, features: torch.Tensor) -> torch.Tensor:
        if not self.bf16:
            return trunk(features)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            latent = trunk(features)
        return latent.float()

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self._run(self.policy_net, features)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self._run(self.value_net, features)


class AllstepsPolicy(ActorCriticPolicy):
    """SB3 actor-critic with :class:`AllstepsExtractor` and a tanh-bounded Gaussian mean."""

    def _build_mlp_extractor(self) -> None:
        hidden = self.net_arch["pi"] if isinstance(self.net_arch, dict) else self.net_arch
        self.mlp_extractor = AllstepsExtractor(self.features_dim, tuple(hidden))

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)  # the optimizer already holds action_net's weights; Tanh has none
        self.action_net = torch.nn.Sequential(self.action_net, torch.nn.Tanh())
