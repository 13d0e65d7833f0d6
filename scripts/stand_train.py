"""Fine-tune a stander from the walker with PPO, from the walk's hard arrivals (session 52; humanoid_stones/stand.py).

The walker's deterministic level-5 walk is collected (``--collect-batches`` x ``--envs`` episodes from seed
``--collect-seed``, layouts no evaluation uses), every arrival kept as a snapshot with the walker's V_o; the arrivals
with V_o below the ``--quantile`` quantile start the stander's episodes (``StandVecEnv``: the task's reward without
progress, step and target bonus; a fall or ``--horizon`` steps ends one). The first ``--critic-warmup`` updates fit
the critic alone (the walker's V_o values its walk, not a stand). ``--init fresh`` (session 53) starts instead from new
weights of the walker's architecture (ALLSTEPS's actor and critic, 5 x 256) with ALLSTEPS's PPO settings: five
fine-tuning runs from the walker's weights walked on, so the stand is learned as a skill of its own; ``--starts both``
mixes the rests on stone 0 (``--rest-share``) into the arrivals, and ``--speed-scale`` slows each start down (a
curriculum). Checkpoints (``model.zip``, atomic; ``--keep-every`` keeps ``model-<steps>.zip`` too) and a log
(``log.jsonl``) go to ``--out`` every update; started again with the same ``--out``, it resumes from ``model.zip``.

Session 53's stages (``training/humanoid-stander-fresh*/FORK.md``): from new weights the stander learned to stand from
rest (fresh-rest2) but not to stop from the walk's arrivals, not even with their velocities scaled down (fresh-walk,
fresh-slow).

    python scripts/stand_train.py --out training/humanoid-stander --timesteps 4000000
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from chunkrl.envs.humanoid_stones.probe import expert_batch, take_row, values
from chunkrl.envs.humanoid_stones.stand import WALK_TERMS, ScaleReward, StandVecEnv, collect_arrivals
from chunkrl.envs.humanoid_stones.task import TERMS
from chunkrl.experts.allsteps_policy import AllstepsPolicy
from chunkrl.nets import atomic_write_json


class Log(BaseCallback):
    """Per update: the finished episodes' falls and lengths, PPO's statistics; an atomic checkpoint."""

    def __init__(self, out: Path, warmup: int, actor_params: list, t0: float, reward_scale: float = 1.0,
                 keep_every: int = 0):
        super().__init__()
        self.out, self.warmup, self.actor_params, self.t0 = out, warmup, actor_params, t0
        self.reward_scale, self.keep_every = reward_scale, keep_every
        self.ep_len, self.ep_fell, self.ep_ret = [], [], []
        self._len = self._ret = None

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._len, self._ret = np.zeros(n, int), np.zeros(n)
        self._freeze(self._count() < self.warmup)

    def _count(self) -> int:
        p = self.out / "log.jsonl"
        return sum(1 for _ in p.open()) if p.exists() else 0

    def _freeze(self, frozen: bool) -> None:
        for p in self.actor_params:
            p.requires_grad_(not frozen)

    def _on_step(self) -> bool:
        r, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
        self._len += 1
        self._ret += r / self.reward_scale  # the task's own units
        for i in np.flatnonzero(dones):
            self.ep_len.append(int(self._len[i]))
            self.ep_fell.append(bool(infos[i]["fell"]))
            self.ep_ret.append(float(self._ret[i]))
            self._len[i], self._ret[i] = 0, 0.0
        return True

    def _on_rollout_end(self) -> None:
        done = self._count()
        self._freeze(done < self.warmup)  # the update that follows this rollout
        logger = self.model.logger.name_to_value
        row = {"update": done, "timesteps": int(self.model.num_timesteps), "seconds": time.time() - self.t0,
               "episodes": len(self.ep_len), "fall_rate": float(np.mean(self.ep_fell)) if self.ep_fell else None,
               "mean_length": float(np.mean(self.ep_len)) if self.ep_len else None,
               "mean_return": float(np.mean(self.ep_ret)) if self.ep_ret else None,
               "actor_frozen": done < self.warmup,
               **{k.split("/")[-1]: float(v) for k, v in logger.items() if k.startswith("train/")}}
        # train/ values are the previous update's (SB3 logs them after train()); kept as such
        with (self.out / "log.jsonl").open("a") as f:
            f.write(json.dumps(row) + "\n")
        tmp = self.out / "model.tmp.zip"
        self.model.save(tmp)
        os.replace(tmp, self.out / "model.zip")
        if self.keep_every and (done + 1) % self.keep_every == 0:
            # session 53: a run from new weights at lr 3e-4 collapsed in one update (approx. KL 0.116) after its best,
            # and only the latest checkpoint had been kept
            shutil.copyfile(self.out / "model.zip", tmp)  # the checkpoint just written, not saved again
            os.replace(tmp, self.out / f"model-{self.model.num_timesteps}.zip")
        print(json.dumps({k: row[k] for k in ("update", "timesteps", "episodes", "fall_rate", "mean_length",
                                              "mean_return")}), flush=True)
        self.ep_len, self.ep_fell, self.ep_ret = [], [], []


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="src/chunkrl/shipped/humanoid/expert/model.zip", help="the walker (SB3 .zip)")
    p.add_argument("--out", required=True, help="run directory (model.zip, log.jsonl, config.json)")
    p.add_argument("--level", type=int, default=5)
    p.add_argument("--envs", type=int, default=100)
    p.add_argument("--collect-batches", type=int, default=2)
    p.add_argument("--collect-seed", type=int, default=500000)
    p.add_argument("--starts", choices=("arrivals", "reset", "both"), default="arrivals",
                   help="the walk's arrivals, its resets (at rest on stone 0: is a stand learnable at all?), or both")
    p.add_argument("--rest-share", type=float, default=0.0,
                   help="with --starts both: about this share of the starts at rest (the rests repeated)")
    p.add_argument("--speed-scale", type=float, nargs=2, default=[1.0, 1.0], metavar=("LOW", "HIGH"),
                   help="each start's velocities times U(LOW, HIGH) (StandVecEnv.speed_scale)")
    p.add_argument("--told", action="store_true",
                   help="the stone stood on at the start is observed as the layout's last (StandVecEnv.told)")
    p.add_argument("--told-ahead", type=int, default=0,
                   help="with --told: the stone this many after the one stood on is observed as the last")
    p.add_argument("--init", choices=("walker", "fresh"), default="walker",
                   help="fine-tune the walker's weights, or new weights with ALLSTEPS's PPO settings")
    p.add_argument("--reward-scale", type=float, default=1.0, help="PPO sees the reward times this")
    p.add_argument("--quantile", type=float, default=0.4, help="start from the arrivals with V_o below this quantile")
    p.add_argument("--horizon", type=int, default=400, help="stand steps per episode (then a time limit)")
    p.add_argument("--speed-cost", type=float, default=0.0, help="StandVecEnv.speed_cost (per m/s, per step)")
    p.add_argument("--dropped", nargs="+", default=list(WALK_TERMS), choices=TERMS,
                   help="the task's reward terms the stander is not paid (StandVecEnv.dropped)")
    p.add_argument("--lr", type=float, default=3e-5)
    p.add_argument("--std", type=float, default=0.06, help="the stander's action std at the start")
    p.add_argument("--target-kl", type=float, default=0.03)
    p.add_argument("--critic-warmup", type=int, default=3, help="first updates with the actor frozen")
    p.add_argument("--timesteps", type=int, default=4_000_000, help="total, counting earlier sessions'")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--keep-every", type=int, default=0, help="also keep model-<steps>.zip every this many updates")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (2 for --init fresh: its full 10-epoch updates bound the run on one)")
    a = p.parse_args(argv)
    if not 0.0 < a.quantile <= 1.0:
        p.error("--quantile must be in (0, 1]")
    if not 0.0 <= a.rest_share < 1.0:
        p.error("--rest-share must be in [0, 1)")
    if a.told_ahead and not a.told:
        p.error("--told-ahead needs --told")
    if a.told_ahead < 0:
        p.error("--told-ahead must be >= 0")
    if not a.reward_scale > 0:
        p.error("--reward-scale must be > 0")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(a.threads)

    walker, env = expert_batch(a.policy, a.level, a.envs, a.collect_seed)
    t0 = time.time()
    snaps, vals, rests = [], [], []
    for b in range(a.collect_batches):
        env.seed_rows([a.collect_seed + b * a.envs + i for i in range(a.envs)])
        if a.starts in ("reset", "both"):  # the episode's first state: the running start at rest on stone 0
            obs = env.reset()
            rests += [take_row(env, i) for i in range(a.envs)]
            if a.starts == "reset":
                snaps += rests[-a.envs:]
                vals.append(values(walker, obs))
                continue
        arr = collect_arrivals(walker, env)
        snaps += arr.snaps
        vals.append(arr.value)
    vals = np.concatenate(vals)
    cut = float(np.quantile(vals, a.quantile))
    # strictly below the cut, as the committed stander runs drew them; --quantile 1.0 keeps every arrival
    hard = [s for s, v in zip(snaps, vals) if v < cut or a.quantile == 1.0]
    if a.starts == "both":  # the rests repeated to make up --rest-share of the starts (at least once)
        hard += rests * max(1, round(a.rest_share / (1 - a.rest_share) * len(hard) / len(rests)))
    print(f"{len(snaps)} {a.starts} in {time.time() - t0:.0f} s; V_o quantile {a.quantile}: {cut:.1f}; "
          f"{len(hard)} starts ({len(rests)} at rest)", flush=True)
    config = {**vars(a), "arrivals": len(snaps), "starts": len(hard), "rests": len(rests), "value_cut": cut}
    atomic_write_json(out / "config.json", config)

    stand_env = StandVecEnv(env, hard, a.horizon, seed=a.seed, speed_cost=a.speed_cost,
                            dropped=tuple(a.dropped), speed_scale=tuple(a.speed_scale), told=a.told,
                            told_ahead=a.told_ahead)
    if a.reward_scale != 1.0:
        stand_env = ScaleReward(stand_env, a.reward_scale)
    resume = (out / "model.zip").exists()
    custom = {"learning_rate": a.lr, "target_kl": a.target_kl}
    if resume or a.init == "walker":
        model = PPO.load(out / "model.zip" if resume else a.policy, env=stand_env, device="cpu",
                         custom_objects=custom)
    else:  # ALLSTEPS's PPO (allsteps.md), with the walker's discount: the stand is judged by the walk's critic
        arch = [256] * 5
        model = PPO(AllstepsPolicy, stand_env, n_steps=400, batch_size=1024, n_epochs=10, gamma=walker.gamma,
                    gae_lambda=0.95, learning_rate=a.lr, clip_range=0.2, target_kl=a.target_kl, vf_coef=1.0,
                    max_grad_norm=2.0, seed=a.seed, device="cpu", verbose=0,
                    policy_kwargs=dict(net_arch=dict(pi=arch, vf=arch), activation_fn=torch.nn.ReLU,
                                       log_std_init=math.log(a.std), optimizer_kwargs=dict(eps=1e-5)))
    if not resume:
        with torch.no_grad():
            model.policy.log_std.fill_(math.log(a.std))
        model.num_timesteps = 0  # --timesteps counts the stander's own steps, not the walker's 492.8M
    pol = model.policy
    actor = [pol.log_std, *pol.mlp_extractor.policy_net.parameters(), *pol.action_net.parameters()]
    remaining = a.timesteps - model.num_timesteps
    if remaining <= 0:
        print(f"already at {model.num_timesteps} steps")
        return
    log = Log(out, a.critic_warmup, actor, t0, a.reward_scale, a.keep_every)
    model.learn(remaining, callback=log, reset_num_timesteps=False)


if __name__ == "__main__":
    main()
