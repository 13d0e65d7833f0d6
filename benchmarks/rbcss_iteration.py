"""Where one RBCSS iteration's time goes: roll-out (collection) vs training vs evaluation.

Runs a few RBCSS iterations on a task with the Table 6.2 defaults and prints, per
iteration, the seconds in each phase and the roll-out : training ratio (one process, side
by side). Run: python benchmarks/rbcss_iteration.py --task pendulum --H 8
"""

import argparse

import numpy as np
import torch

from chunkrl.envs import make_env
from chunkrl.experts.expert import load_expert
from chunkrl.learners.distill import DistillConfig, distill
from chunkrl.shipped import shipped_expert_dir


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="pendulum")
    ap.add_argument("--H", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--steps-per-iteration", type=int, default=1000)
    ap.add_argument("--eval-episodes", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(1)
    env = make_env(args.task)
    expert = load_expert(shipped_expert_dir(args.task), env)
    cfg = DistillConfig(H=args.H, iterations=args.iterations, steps_per_iteration=args.steps_per_iteration,
                        eval_episodes=args.eval_episodes, early_stop=False)
    _, recs = distill(cfg, expert, lambda: make_env(args.task))
    print(f"{args.task} H={args.H}, {args.steps_per_iteration} roll-out steps/iteration, "
          f"max {cfg.max_updates} updates of batch {cfg.batch_size}, eval {args.eval_episodes} episodes")
    for r in recs:
        print(f"  iteration {r['iteration']}: roll-out {r['collect_s']:.2f} s ({args.steps_per_iteration / r['collect_s']:.0f} steps/s), "
              f"training {r['train_s']:.2f} s ({r['updates']} updates, {1e3 * r['train_s'] / max(r['updates'], 1):.2f} ms each), "
              f"evaluation {r['eval_s']:.2f} s; roll-out/training = {r['collect_s'] / r['train_s']:.2f}")
    c, t, e = (np.mean([r[k] for r in recs]) for k in ("collect_s", "train_s", "eval_s"))
    total = c + t + e
    print(f"mean share: roll-out {c / total:.0%}, training {t / total:.0%}, evaluation {e / total:.0%}")


if __name__ == "__main__":
    main()
