"""The standard evaluation of a humanoid training fork against the shipped expert (sessions 43-49).

Every fork since session 43 was judged the same way, by a /tmp driver that did not survive its session:
deterministic evaluations at levels 1-5 (20 episodes from seed 10000) and at level 5 over 5 x 100 episodes
(seeds 20000, 30000, .., 60000), each paired episode by episode (``chunkrl compare``) with the same
evaluations of the baseline. This is that driver.

Output, under ``results/humanoid/``:
    walker3d-NAME-level{1..5}/eval.json               20 episodes, seed 10000
    walker3d-NAME-level5-100eps[-seedS]/eval.json     100 episodes, seeds 20000 (no suffix), 30000 .. 60000
    paired-BASE-NAME/paired.json                      the 500 level-5 episodes paired with BASE's, with the
                                                      failures per stone kind of both (compare's *_by_last_step)
    paired-BASE-NAME/paired-level{1..5}.json          the 20-episode evaluations paired

An evaluation whose eval.json already exists is not run again (so a stopped run resumes); pass ``--force``
to rerun. The baseline's evaluations must exist (for the shipped expert they are committed).

    python scripts/fork_eval.py --policy training/humanoid-failedclimbs/model.zip --name failedclimbs-513.6M
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

RESULTS = Path("results/humanoid")
LEVEL_SEED = 10000
LEVEL_EPISODES = 20
L5_SEEDS = (20000, 30000, 40000, 50000, 60000)
L5_EPISODES = 100


def level_dir(name: str, level: int) -> Path:
    return RESULTS / f"walker3d-{name}-level{level}"


def l5_dir(name: str, seed: int) -> Path:
    # The first seed has no suffix: that is how the shipped expert's committed evaluations are named.
    suffix = "" if seed == L5_SEEDS[0] else f"-seed{seed}"
    return RESULTS / f"walker3d-{name}-level5-100eps{suffix}"


def run(cmd: list[str]) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def evaluate(policy: str, out: Path, level: int, episodes: int, seed: int, force: bool) -> None:
    if (out / "eval.json").exists() and not force:
        print(f"= {out} exists", flush=True)
        return
    run(["chunkrl", "evaluate", "--task", "humanoid", "--policy", policy, "--level", str(level),
         "--episodes", str(episodes), "--seed", str(seed), "--out", str(out)])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", required=True, help="the fork's model.zip (or expert dir)")
    p.add_argument("--name", required=True, help="results name, e.g. failedclimbs-513.6M")
    p.add_argument("--base", default="std045-492.8M", help="the baseline's results name (default: the shipped)")
    p.add_argument("--skip-levels", action="store_true", help="only the 5 x 100 level-5 evaluations")
    p.add_argument("--force", action="store_true", help="rerun evaluations whose eval.json exists")
    args = p.parse_args(argv)

    if not Path(args.policy).exists():
        sys.exit(f"fork_eval: no policy at {args.policy}")
    levels = [] if args.skip_levels else [1, 2, 3, 4, 5]
    missing = [d for d in [level_dir(args.base, lv) for lv in levels] + [l5_dir(args.base, s) for s in L5_SEEDS]
               if not (d / "eval.json").exists()]
    if missing:
        sys.exit(f"fork_eval: the baseline {args.base!r} lacks {', '.join(map(str, missing))}")

    for lv in levels:
        evaluate(args.policy, level_dir(args.name, lv), lv, LEVEL_EPISODES, LEVEL_SEED, args.force)
    for s in L5_SEEDS:
        evaluate(args.policy, l5_dir(args.name, s), 5, L5_EPISODES, s, args.force)

    paired = RESULTS / f"paired-{args.base}-{args.name}"
    paired.mkdir(parents=True, exist_ok=True)
    for lv in levels:
        run(["chunkrl", "compare", "--before", str(level_dir(args.base, lv)), "--after", str(level_dir(args.name, lv)),
             "--out", str(paired / f"paired-level{lv}.json")])
    run(["chunkrl", "compare", "--before", *[str(l5_dir(args.base, s)) for s in L5_SEEDS],
         "--after", *[str(l5_dir(args.name, s)) for s in L5_SEEDS], "--out", str(paired / "paired.json")])


if __name__ == "__main__":
    main()
