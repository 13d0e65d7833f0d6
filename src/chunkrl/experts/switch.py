"""A humanoid expert that hands the big steps up to a climb specialist (session 49).

Why: session 48 (``scripts/climb_rescue.py``) found a failed big step up settled on arrival one stone before the high
stone, and most of those failures passable by a searched correction; but six fine-tuning arms of the whole walk from
492.8M (std, learning-rate floor, adaptive sampling, restarts at the failed climbs) moved nothing at level 5, each held
to a learning rate that keeps the rest of the walk. A specialist fine-tuned on the climbs alone may forget the rest of
the walk, because it only acts while a climb is under way: this module is that switch.

The window is read off one observation (the 65-value one, ``observe_behind``): the target stone's top stands more than
``rise`` above the top of the stone behind it, i.e. the walk is stepping from the stone before a big step up onto the
high stone (``BIG_STEP_DZ``, the climbs ``visited.py``'s ``failed_climbs`` restarts at). Both dz values are relative to
the root, so their difference is the step's rise exactly, whatever the root does. The switch is stateless, so the
composite is an :class:`~chunkrl.experts.expert.Expert` like any other (the chunk learners and ``evaluate`` use it
unchanged).

A directory holding ``switch.json`` is such an expert for :func:`~chunkrl.experts.expert.load_expert`::

    {"base": "training/humanoid-walker3d", "climb": "training/humanoid-climbspec", "rise": 0.3}

(paths relative to the directory, or absolute; an optional ``"hold"`` is :class:`ClimbSwitchConfig`'s).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.task import OBS_DIM_BEHIND, OBS_ROBOT
from chunkrl.errors import ChunkRLError
from chunkrl.experts.expert import Expert

TARGET_DZ = OBS_ROBOT + 2  # the target stone's dz (top minus root), _observe's slot k = 0
BEHIND_DZ = OBS_ROBOT + 5 * 2 + 2  # the stone behind the target's dz, the slot after the two targets
SWITCH_FILE = "switch.json"


@dataclass(frozen=True)
class ClimbSwitchConfig:
    rise: float = BIG_STEP_DZ
    """The climb window: the target's top more than this above the stone behind it (m)."""
    hold: float | None = None
    """Also while the stone behind the target stands less than this below the root (m). Why: the target advances
    after 2 steps of contact with it, so the first window ends as the foot lands on the high stone, and most failed
    climbs fall after that (session 48: 225 of 297 on the high stone). The stone behind's rise over the one before it
    is not observed, so this reads the climb off the root still being low over the stone just climbed: on a level-5
    walk of the shipped expert (40 rows x 700 steps) the root stands 1.21 m above the stone behind (median; 5-95 %
    1.03-1.27 m) except after a big step up (median 1.04 m); hold 1.05 takes 52 % of the steps after a big step up and
    6 % of the others."""

    def __post_init__(self):
        if not 0.0 < self.rise < 1.0:
            raise ValueError(f"rise must be in (0, 1) m, got {self.rise}")
        if self.hold is not None and not 0.0 < self.hold < 2.0:
            raise ValueError(f"hold must be in (0, 2) m, got {self.hold}")


def climb_window(obs: np.ndarray, cfg: ClimbSwitchConfig) -> np.ndarray:
    """(B, 65) observations -> (B,) bool: the walk is stepping onto a big step up."""
    obs = np.asarray(obs)
    if obs.ndim != 2 or obs.shape[1] != OBS_DIM_BEHIND:
        raise ValueError(f"the climb switch reads the stone behind the target: wants obs (B, {OBS_DIM_BEHIND}), "
                         f"got {obs.shape}")
    window = obs[:, TARGET_DZ] - obs[:, BEHIND_DZ] > cfg.rise
    if cfg.hold is not None:
        window |= obs[:, BEHIND_DZ] > -cfg.hold
    return window


def switching_expert(base: Expert, climb: Expert, cfg: ClimbSwitchConfig = ClimbSwitchConfig()) -> Expert:
    """``climb``'s actions inside the climb window, ``base``'s elsewhere; V_o and ``actor`` are the base's.

    The composite keeps the base's value function (what the chunk runtime's Eq. 5.1 check reads) and no single
    ``actor`` network to bootstrap from or export, since no one network gives its actions.
    """
    for name, e in (("base", base), ("climb", climb)):
        if e.obs_dim != OBS_DIM_BEHIND:
            raise ChunkRLError(f"the climb switch needs experts observing {OBS_DIM_BEHIND} values; the {name} expert "
                               f"({e.source}) observes {e.obs_dim}")
    if climb.act_dim != base.act_dim or not (np.array_equal(climb.act_low, base.act_low)
                                             and np.array_equal(climb.act_high, base.act_high)):
        raise ChunkRLError(f"the climb expert ({climb.source}) and the base ({base.source}) act differently")

    def det(obs):
        return _switched(obs, base.act, climb.act)

    sto = None
    if base.stochastic_fn is not None and climb.stochastic_fn is not None:
        def sto(obs, rng):
            return _switched(obs, lambda o: base.sample(o, rng), lambda o: climb.sample(o, rng))

    def _switched(obs, base_fn, climb_fn):
        # each expert is queried on its own rows only (the climb window is a few % of a walk's steps)
        w = climb_window(obs, cfg)
        out = np.empty((len(obs), base.act_dim), np.float32)
        for rows, fn in ((~w, base_fn), (w, climb_fn)):
            if rows.any():
                out[rows] = fn(obs[rows])
        return out

    return replace(base, deterministic_fn=det, stochastic_fn=sto, actor=None,
                   source=f"switch(base={base.source}, climb={climb.source}, rise={cfg.rise}, hold={cfg.hold})",
                   meta={**base.meta, "switch": {"base": base.source, "climb": climb.source, "rise": cfg.rise,
                                                 "hold": cfg.hold}})


def read_switch(path: str | Path) -> tuple[Path, Path, ClimbSwitchConfig]:
    """(base path, climb path, config) from a directory's ``switch.json``; paths relative to the directory."""
    path = Path(path)
    try:
        spec = json.loads((path / SWITCH_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ChunkRLError(f"cannot read {path / SWITCH_FILE}: {exc.__class__.__name__}: {exc}") from None
    missing = {"base", "climb"} - set(spec)
    unknown = set(spec) - {"base", "climb", "rise", "hold"}
    if missing or unknown:
        raise ChunkRLError(f"{path / SWITCH_FILE} needs 'base' and 'climb' (and optionally 'rise', 'hold'); "
                           f"missing {sorted(missing)}, unknown {sorted(unknown)}")

    def resolve(p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else path / q

    hold = spec.get("hold")
    cfg = ClimbSwitchConfig(rise=float(spec.get("rise", BIG_STEP_DZ)), hold=None if hold is None else float(hold))
    return resolve(spec["base"]), resolve(spec["climb"]), cfg


def load_switch(path: str | Path) -> Expert:
    """The composite expert a directory's ``switch.json`` describes."""
    from chunkrl.experts.expert import load_expert

    base, climb, cfg = read_switch(path)
    return switching_expert(load_expert(base), load_expert(climb), cfg)
