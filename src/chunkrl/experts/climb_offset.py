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

(optionally ``approach_gain`` / ``after_gain``, a gain per joint on the base's own action, and ``value_below``, a gate
on the base's V_o).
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
from chunkrl.experts.switch import ClimbSwitchConfig, climb_window

OFFSET_FILE = "offset.json"
CONTACT_RIGHT, CONTACT_LEFT = OBS_ROBOT - 2, OBS_ROBOT - 1  # task.py _observe: foot contacts (right, left)


@dataclass(frozen=True)
class ClimbOffset:
    """The correction (action units, (nu,) each, for the right leg in stance) and the window that places it: per phase
    an offset, and optionally a gain on the base's own action (``a = mu + b + g * mu``, 0: none)."""

    approach: np.ndarray
    after: np.ndarray
    window: ClimbSwitchConfig = ClimbSwitchConfig(hold=1.05)
    approach_gain: np.ndarray | None = None
    after_gain: np.ndarray | None = None
    value_below: float | None = None
    """Apply the correction only where the base's V_o is below this (None: always in the window). Why: at the
    snapshot on arrival before a big step up the shipped expert's critic ranks the climbs that will fail below those
    that will pass with AUC 0.96 (1,139 climbs, session 50), so a gate on V_o leaves the climbs that pass anyway
    alone, where an ungated correction breaks ~5 % of them."""

    def __post_init__(self):
        a = np.asarray(self.approach, float)
        parts = {"approach": a, "after": np.asarray(self.after, float)}
        for name in ("approach_gain", "after_gain"):
            g = getattr(self, name)
            parts[name] = np.zeros_like(a) if g is None else np.asarray(g, float)
        if a.ndim != 1 or any(v.shape != a.shape or not np.isfinite(v).all() for v in parts.values()):
            raise ValueError(f"approach, after and the gains must be finite (nu,) vectors of one size, got "
                             f"{ {k: v.shape for k, v in parts.items()} }")
        if self.window.hold is None and (np.any(parts["after"] != 0) or np.any(parts["after_gain"] != 0)):
            raise ValueError("an 'after' correction needs the window's hold (it places the after phase)")
        for k, v in parts.items():
            object.__setattr__(self, k, v)
        if self.value_below is not None and not np.isfinite(self.value_below):
            raise ValueError(f"value_below must be finite or None, got {self.value_below}")

    @property
    def has_gains(self) -> bool:
        return bool(np.any(self.approach_gain != 0) or np.any(self.after_gain != 0))

    def to_vector(self, gains: bool | None = None) -> np.ndarray:
        """(2 nu,): approach then after; with gains (default: if any is set) (4 nu,): then their gains (the vector
        ``scripts/climb_es.py`` searches)."""
        parts = [self.approach, self.after]
        if self.has_gains if gains is None else gains:
            parts += [self.approach_gain, self.after_gain]
        return np.concatenate(parts)

    @classmethod
    def from_vector(cls, theta: np.ndarray, window: ClimbSwitchConfig, nu: int) -> ClimbOffset:
        theta = np.asarray(theta, float)
        if theta.ndim != 1 or theta.size not in (2 * nu, 4 * nu):
            raise ValueError(f"theta must be a (2 nu,) or (4 nu,) vector, nu = {nu}; got {theta.shape}")
        approach, after, approach_gain, after_gain = _split(theta, nu)
        return cls(approach, after, window, approach_gain, after_gain)


def _split(theta: np.ndarray, nu: int) -> list:
    """(..., 2 nu) or (..., 4 nu) -> [approach, after, approach_gain or None, after_gain or None]."""
    parts = [theta[..., k * nu:(k + 1) * nu] for k in range(theta.shape[-1] // nu)]
    if len(parts) not in (2, 4):
        raise ValueError(f"a climb correction has 2 or 4 blocks of {nu} values, got {theta.shape[-1]}")
    return parts + [None] * (4 - len(parts))


def phases(obs: np.ndarray, window: ClimbSwitchConfig) -> tuple[np.ndarray, np.ndarray]:
    """(B, 65) observations -> ((B,) approach, (B,) after) bool, disjoint."""
    approach = climb_window(obs, replace(window, hold=None))  # the switch's window: its checks, its rise
    after = climb_window(obs, window) & ~approach if window.hold is not None else np.zeros_like(approach)
    return approach, after


def correction(obs: np.ndarray, mu: np.ndarray, theta: np.ndarray, window: ClimbSwitchConfig,
               mirror: Mirror, value: np.ndarray | None = None, value_below: float | None = None) -> np.ndarray:
    """(B, nu) what the climb correction adds to the base's mean actions ``mu`` (B, nu) at ``obs`` (B, 65), before
    the clip. ``theta`` is :meth:`ClimbOffset.to_vector`'s, (P,), or one candidate per row, (B, P): the search
    evaluates them side by side.

    Right leg in stance (f = 1) the right-stance vectors apply; left (f = -1) their mirror images; in between the
    blend, so the correction is left-right equivariant. The mirror of an offset is the action's (permute, change
    sign); of a gain, the permutation only, since the gain multiplies the base's action, which mirrors itself.
    With ``value_below``, only the rows whose ``value`` (B,) (the base's V_o at ``obs``) is below it."""
    mu = np.asarray(mu, float)
    theta = np.broadcast_to(np.asarray(theta, float), (len(mu), np.shape(theta)[-1]))
    parts = _split(theta, mu.shape[1])
    in_approach, in_after = phases(obs, window)
    if value_below is not None:
        if value is None or np.shape(value) != (len(mu),):
            raise ValueError(f"a value gate needs the base's V_o per row, ({len(mu)},); got "
                             f"{None if value is None else np.shape(value)}")
        low = np.asarray(value) < value_below
        in_approach, in_after = in_approach & low, in_after & low
    f = (np.asarray(obs[:, CONTACT_RIGHT], float) - np.asarray(obs[:, CONTACT_LEFT], float))[:, None]
    r, l_ = 0.5 * (1.0 + f), 0.5 * (1.0 - f)
    out = np.zeros_like(mu)
    for rows, b, g in ((in_approach, parts[0], parts[2]), (in_after, parts[1], parts[3])):
        d = r * b + l_ * mirror.act(b)  # right stance: b; left stance: M(b)
        if g is not None:
            d = d + (r * g + l_ * g[:, mirror.act_perm]) * mu
        out[rows] = d[rows]
    return out


def offset_expert(base: Expert, offset: ClimbOffset, mirror: Mirror) -> Expert:
    """``base``'s mean action plus ``offset`` inside the climb (clipped to the bounds); the base's elsewhere, to the
    bit. V_o is the base's; no single ``actor`` network gives the actions."""
    if base.obs_dim != OBS_DIM_BEHIND:
        raise ChunkRLError(f"the climb offset needs an expert observing {OBS_DIM_BEHIND} values; {base.source} "
                           f"observes {base.obs_dim}")
    if offset.approach.size != base.act_dim:
        raise ChunkRLError(f"the offset has {offset.approach.size} actions, the expert {base.act_dim}")
    if offset.value_below is not None and not base.has_value:
        raise ChunkRLError(f"the offset is gated on V_o but {base.source} has no value function")

    theta = offset.to_vector()

    def corrected(obs, a):
        obs = np.asarray(obs)
        v = None
        if offset.value_below is not None:  # the critic only on the rows in the climb window (a few % of a walk)
            w = climb_window(obs, offset.window)
            v = np.full(len(obs), np.inf)
            if w.any():
                v[w] = np.asarray(base.value(obs[w]), float).reshape(-1)
        d = correction(obs, a, theta, offset.window, mirror, v, offset.value_below)
        return np.clip(a + d, base.act_low, base.act_high).astype(np.float32)

    def det(obs):
        return corrected(obs, base.act(obs))

    sto = None
    if base.stochastic_fn is not None:
        def sto(obs, rng):
            return corrected(obs, base.sample(obs, rng))

    spec = {"base": base.source, **_spec(offset)}
    return replace(base, deterministic_fn=det, stochastic_fn=sto, actor=None,
                   source=f"climb_offset(base={base.source}, rise={offset.window.rise}, hold={offset.window.hold})",
                   meta={**base.meta, "climb_offset": spec})


def _spec(offset: ClimbOffset) -> dict:
    spec = {"rise": offset.window.rise, "hold": offset.window.hold, "approach": offset.approach.tolist(),
            "after": offset.after.tolist()}
    if offset.has_gains:
        spec |= {"approach_gain": offset.approach_gain.tolist(), "after_gain": offset.after_gain.tolist()}
    if offset.value_below is not None:
        spec["value_below"] = offset.value_below
    return spec


def write_offset(path: str | Path, base: str | Path, offset: ClimbOffset, extra: dict | None = None) -> Path:
    """Write ``path/offset.json`` (``base`` as given: relative to ``path`` or absolute); ``extra`` goes under
    "search" (what found it)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    spec = {"base": str(base), **_spec(offset)}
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
    unknown = set(spec) - {"base", "approach", "after", "approach_gain", "after_gain", "value_below", "rise", "hold",
                           "search"}
    if missing or unknown:
        raise ChunkRLError(f"{path / OFFSET_FILE} needs 'base', 'approach' and 'after' (and optionally the gains, "
                           f"'rise', 'hold', 'search'); missing {sorted(missing)}, unknown {sorted(unknown)}")
    base = Path(spec["base"])
    hold = spec.get("hold")
    window = ClimbSwitchConfig(rise=float(spec.get("rise", ClimbSwitchConfig.rise)),
                               hold=None if hold is None else float(hold))
    try:
        gains = [None if spec.get(k) is None else np.asarray(spec[k], float) for k in ("approach_gain", "after_gain")]
        vb = spec.get("value_below")
        offset = ClimbOffset(np.asarray(spec["approach"], float), np.asarray(spec["after"], float), window, *gains,
                             None if vb is None else float(vb))
    except ValueError as exc:
        raise ChunkRLError(f"{path / OFFSET_FILE}: {exc}") from None
    return (base if base.is_absolute() else path / base), offset


def load_offset(path: str | Path) -> Expert:
    """The corrected expert a directory's ``offset.json`` describes."""
    from chunkrl.envs.mirror import task_mirror
    from chunkrl.experts.expert import load_expert

    base, offset = read_offset(path)
    return offset_expert(load_expert(base), offset, task_mirror("humanoid", observe_behind=True))
