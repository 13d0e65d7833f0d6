"""A humanoid expert with one learned correction per phase of the big step up (session 50).

Why: session 48's search (``envs/humanoid_stones/rescue.py``) passed 61-67 % of the shipped expert's failed big steps
up, each with its own smooth offset to the mean action, but neither regressing the actor onto those passes nor seven
PPO arms moved the climbs: the passes are narrow, one per climb, and their state-conditional average is not a pass.
What is left open is whether *one* correction shared by every climb helps, the way a coach's "push harder off the low
stone" would. This module is that correction as an expert; ``scripts/climb_es.py`` searches it over many climbs at
once with evolution strategies.

The correction is a constant offset added to the base's mean action (then clipped to the action bounds), one per
phase of the climb, read off one 65-value observation with the climb switch's window (``experts/switch.py``):

- *approach*: the target's top stands more than ``rise`` above the stone behind it (from the arrival on the stone
  before the high one until the foot lands on the high stone);
- *after*: outside that, while the root stands less than ``hold`` above the stone behind the target (the push-up
  after landing on the high stone, where most failed climbs fall; ``ClimbSwitchConfig.hold``).

Each offset is given for the right leg in stance and is mirrored (``envs/humanoid_stones/mirror.py``) for the left:
``b(f) = (1 + f) / 2 * b + (1 - f) / 2 * M(b)`` with ``f`` = right contact - left contact, so the correction is
left-right equivariant (the mirrored state gets the mirrored correction) and in double support or flight it is the
symmetric part of ``b``. A stateless function of the observation, so the composite is an
:class:`~chunkrl.experts.expert.Expert` like any other; a directory holding ``offset.json`` loads through
:func:`~chunkrl.experts.expert.load_expert`::

    {"base": "../../src/chunkrl/shipped/humanoid/expert", "rise": 0.3, "hold": 1.05,
     "approach": [21 floats], "after": [21 floats]}
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from chunkrl.envs.humanoid_stones.task import OBS_DIM_BEHIND, OBS_ROBOT
from chunkrl.envs.mirror import Mirror
from chunkrl.errors import ChunkRLError
from chunkrl.experts.expert import Expert
from chunkrl.experts.switch import BEHIND_DZ, TARGET_DZ, ClimbSwitchConfig

OFFSET_FILE = "offset.json"
CONTACT_RIGHT, CONTACT_LEFT = OBS_ROBOT - 2, OBS_ROBOT - 1  # task.py _observe: foot contacts (right, left)


@dataclass(frozen=True)
class ClimbOffset:
    """The two offsets (action units, (nu,) each, for the right leg in stance) and the window that places them."""

    approach: np.ndarray
    after: np.ndarray
    window: ClimbSwitchConfig = ClimbSwitchConfig(hold=1.05)

    def __post_init__(self):
        a, b = np.asarray(self.approach, float), np.asarray(self.after, float)
        if a.ndim != 1 or a.shape != b.shape or not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError(f"approach and after must be finite (nu,) vectors of one size, got {a.shape}, {b.shape}")
        if self.window.hold is None and np.any(b != 0):
            raise ValueError("an 'after' offset needs the window's hold (it places the after phase)")
        object.__setattr__(self, "approach", a)
        object.__setattr__(self, "after", b)

    def to_vector(self) -> np.ndarray:
        """(2 nu,): approach then after (the vector ``scripts/climb_es.py`` searches)."""
        return np.concatenate([self.approach, self.after])

    @classmethod
    def from_vector(cls, theta: np.ndarray, window: ClimbSwitchConfig) -> ClimbOffset:
        theta = np.asarray(theta, float)
        if theta.ndim != 1 or theta.size % 2:
            raise ValueError(f"theta must be a (2 nu,) vector, got {theta.shape}")
        nu = theta.size // 2
        return cls(theta[:nu], theta[nu:], window)


def phases(obs: np.ndarray, window: ClimbSwitchConfig) -> tuple[np.ndarray, np.ndarray]:
    """(B, 65) observations -> ((B,) approach, (B,) after) bool, disjoint."""
    obs = np.asarray(obs)
    if obs.ndim != 2 or obs.shape[1] != OBS_DIM_BEHIND:
        raise ValueError(f"the climb offset reads the stone behind the target: wants obs (B, {OBS_DIM_BEHIND}), "
                         f"got {obs.shape}")
    approach = obs[:, TARGET_DZ] - obs[:, BEHIND_DZ] > window.rise
    after = np.zeros_like(approach) if window.hold is None else ~approach & (obs[:, BEHIND_DZ] > -window.hold)
    return approach, after


def offsets(obs: np.ndarray, approach: np.ndarray, after: np.ndarray, window: ClimbSwitchConfig,
            mirror: Mirror) -> np.ndarray:
    """(B, nu) offsets for ``obs`` (B, 65). ``approach`` and ``after`` are (nu,) or per row (B, nu): one candidate
    correction per row, as the search evaluates them side by side."""
    in_approach, in_after = phases(obs, window)
    f = (np.asarray(obs[:, CONTACT_RIGHT], float) - np.asarray(obs[:, CONTACT_LEFT], float))[:, None]
    out = np.zeros((len(obs), np.shape(approach)[-1]))
    for rows, b in ((in_approach, approach), (in_after, after)):
        b = np.broadcast_to(np.asarray(b, float), out.shape)
        side = 0.5 * (1.0 + f) * b + 0.5 * (1.0 - f) * mirror.act(b)  # right stance: b; left stance: M(b)
        out[rows] = side[rows]
    return out


def offset_expert(base: Expert, offset: ClimbOffset, mirror: Mirror) -> Expert:
    """``base``'s mean action plus ``offset`` inside the climb (clipped to the bounds); the base's elsewhere, to the
    bit. V_o is the base's; no single ``actor`` network gives the actions."""
    if base.obs_dim != OBS_DIM_BEHIND:
        raise ChunkRLError(f"the climb offset needs an expert observing {OBS_DIM_BEHIND} values; {base.source} "
                           f"observes {base.obs_dim}")
    if offset.approach.size != base.act_dim:
        raise ChunkRLError(f"the offset has {offset.approach.size} actions, the expert {base.act_dim}")

    def corrected(obs, a):
        obs = np.asarray(obs)
        d = offsets(obs, offset.approach, offset.after, offset.window, mirror)
        return np.clip(a + d, base.act_low, base.act_high).astype(np.float32)

    def det(obs):
        return corrected(obs, base.act(obs))

    sto = None
    if base.stochastic_fn is not None:
        def sto(obs, rng):
            return corrected(obs, base.sample(obs, rng))

    spec = {"base": base.source, "rise": offset.window.rise, "hold": offset.window.hold,
            "approach": offset.approach.tolist(), "after": offset.after.tolist()}
    return replace(base, deterministic_fn=det, stochastic_fn=sto, actor=None,
                   source=f"climb_offset(base={base.source}, rise={offset.window.rise}, hold={offset.window.hold})",
                   meta={**base.meta, "climb_offset": spec})


def write_offset(path: str | Path, base: str | Path, offset: ClimbOffset, extra: dict | None = None) -> Path:
    """Write ``path/offset.json`` (``base`` as given: relative to ``path`` or absolute); ``extra`` goes under
    "search" (what found it)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    spec = {"base": str(base), "rise": offset.window.rise, "hold": offset.window.hold,
            "approach": offset.approach.tolist(), "after": offset.after.tolist()}
    if extra:
        spec["search"] = extra
    (path / OFFSET_FILE).write_text(json.dumps(spec, indent=1) + "\n")
    return path / OFFSET_FILE


def read_offset(path: str | Path) -> tuple[Path, ClimbOffset]:
    """(base path, offset) from a directory's ``offset.json``; the base path relative to the directory."""
    path = Path(path)
    try:
        spec = json.loads((path / OFFSET_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ChunkRLError(f"cannot read {path / OFFSET_FILE}: {exc.__class__.__name__}: {exc}") from None
    missing = {"base", "approach", "after"} - set(spec)
    unknown = set(spec) - {"base", "approach", "after", "rise", "hold", "search"}
    if missing or unknown:
        raise ChunkRLError(f"{path / OFFSET_FILE} needs 'base', 'approach' and 'after' (and optionally 'rise', "
                           f"'hold', 'search'); missing {sorted(missing)}, unknown {sorted(unknown)}")
    base = Path(spec["base"])
    hold = spec.get("hold")
    window = ClimbSwitchConfig(rise=float(spec.get("rise", ClimbSwitchConfig.rise)),
                               hold=None if hold is None else float(hold))
    try:
        offset = ClimbOffset(np.asarray(spec["approach"], float), np.asarray(spec["after"], float), window)
    except ValueError as exc:
        raise ChunkRLError(f"{path / OFFSET_FILE}: {exc}") from None
    return (base if base.is_absolute() else path / base), offset


def load_offset(path: str | Path) -> Expert:
    """The corrected expert a directory's ``offset.json`` describes."""
    from chunkrl.envs.mirror import task_mirror
    from chunkrl.experts.expert import load_expert

    base, offset = read_offset(path)
    return offset_expert(load_expert(base), offset, task_mirror("humanoid", observe_behind=True))
