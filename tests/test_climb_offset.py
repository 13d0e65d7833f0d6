"""The climb offset (experts/climb_offset.py): placed by phase of the climb, mirrored for the leg in stance, the base
to the bit outside the climb; an offset.json directory loads as an expert; rescue.replay_offsets replays candidates
side by side, each as if alone."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stable_baselines3 import PPO

from chunkrl.envs.humanoid_stones.landing import BIG_STEP_DZ
from chunkrl.envs.humanoid_stones.probe import expert_batch
from chunkrl.envs.humanoid_stones.rescue import collect, replay_offsets
from chunkrl.envs.humanoid_stones.task import OBS_DIM, OBS_DIM_BEHIND
from chunkrl.envs.mirror import task_mirror
from chunkrl.errors import ChunkRLError
from chunkrl.experts.climb_offset import (CONTACT_LEFT, CONTACT_RIGHT, ClimbOffset, correction, offset_expert, phases,
                                          read_offset, write_offset)
from chunkrl.experts.expert import Expert, load_expert
from chunkrl.experts.switch import BEHIND_DZ, TARGET_DZ, ClimbSwitchConfig
from chunkrl.shipped import shipped_expert_dir

ACT = 21
MIRROR = task_mirror("humanoid", observe_behind=True)
WINDOW = ClimbSwitchConfig(hold=1.05)


def _obs(target_dz, behind_dz, right, left, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(len(target_dz), OBS_DIM_BEHIND)).astype(np.float32)
    obs[:, TARGET_DZ], obs[:, BEHIND_DZ] = target_dz, behind_dz
    obs[:, CONTACT_RIGHT], obs[:, CONTACT_LEFT] = right, left
    return obs


def test_the_phases_and_the_leg_in_stance_place_the_offset():
    # rows: approach (rise 0.4) right stance, approach left stance, approach double support,
    # after (root 0.95 m over the stone behind, no big rise ahead), ordinary walking (1.2 m, flat ahead)
    obs = _obs([-0.55, -0.55, -0.55, -0.95, -1.2], [-0.95, -0.95, -0.95, -0.95, -1.2],
               [1, 0, 1, 1, 1], [0, 1, 1, 0, 0])
    approach, after = phases(obs, WINDOW)
    np.testing.assert_array_equal(approach, [True, True, True, False, False])
    np.testing.assert_array_equal(after, [False, False, False, True, False])
    a, b = np.linspace(-0.2, 0.2, ACT), np.linspace(0.1, -0.3, ACT)
    mu = np.random.default_rng(2).uniform(-0.5, 0.5, (5, ACT))
    d = correction(obs, mu, np.r_[a, b], WINDOW, MIRROR)
    np.testing.assert_allclose(d[0], a)
    np.testing.assert_allclose(d[1], MIRROR.act(a))
    np.testing.assert_allclose(d[2], 0.5 * (a + MIRROR.act(a)))  # both feet down: the symmetric part
    np.testing.assert_allclose(d[3], b)
    np.testing.assert_array_equal(d[4], 0.0)
    assert not np.allclose(MIRROR.act(a), a)  # the test's offset really is one-sided
    # gains scale the base's own action, mirrored by the permutation alone
    ga, gb = np.linspace(0.0, 0.4, ACT), np.linspace(-0.2, 0.0, ACT)
    d = correction(obs, mu, np.r_[a, b, ga, gb], WINDOW, MIRROR)
    np.testing.assert_allclose(d[0], a + ga * mu[0])
    np.testing.assert_allclose(d[1], MIRROR.act(a) + ga[MIRROR.act_perm] * mu[1])
    np.testing.assert_allclose(d[3], b + gb * mu[3])
    np.testing.assert_array_equal(d[4], 0.0)
    with pytest.raises(ValueError, match="2 or 4 blocks"):
        correction(obs, mu, np.zeros(3 * ACT), WINDOW, MIRROR)
    # a gate on V_o: only the rows valued below it (row 0 is, row 1 is not; row 4 is outside the climb anyway)
    value = np.array([100.0, 400.0, 100.0, 100.0, 100.0])
    gated = correction(obs, mu, np.r_[a, b], WINDOW, MIRROR, value, 250.0)
    np.testing.assert_allclose(gated[0], a)
    np.testing.assert_array_equal(gated[1], 0.0)
    np.testing.assert_allclose(gated[[2, 3]], correction(obs, mu, np.r_[a, b], WINDOW, MIRROR)[[2, 3]])
    with pytest.raises(ValueError, match="V_o per row"):
        correction(obs, mu, np.r_[a, b], WINDOW, MIRROR, None, 250.0)
    # no hold: no after phase
    assert not phases(obs, ClimbSwitchConfig())[1].any()
    with pytest.raises(ValueError, match="65"):
        phases(np.zeros((2, OBS_DIM)), WINDOW)


def test_the_offset_is_left_right_equivariant():
    """The mirrored state gets the mirrored correction (dz values do not change under the mirror, the contacts
    swap), per row, with one candidate per row as the search passes them."""
    rng = np.random.default_rng(1)
    n = 64
    obs = _obs(rng.uniform(-1.2, -0.4, n), rng.uniform(-1.2, -0.8, n), rng.integers(0, 2, n), rng.integers(0, 2, n))
    theta = rng.normal(0, 0.1, (n, 4 * ACT))
    mu = rng.uniform(-0.5, 0.5, (n, ACT))
    d = correction(obs, mu, theta, WINDOW, MIRROR)
    assert (np.abs(d).sum(axis=1) > 0).sum() > n // 4
    np.testing.assert_allclose(correction(MIRROR.obs(obs), MIRROR.act(mu), theta, WINDOW, MIRROR), MIRROR.act(d),
                               atol=1e-12)


def _const_expert(value: float, obs_dim: int = OBS_DIM_BEHIND, v_o=None) -> Expert:
    low = np.full(ACT, -1.0, np.float32)

    def det(obs):
        return np.full((len(obs), ACT), value, np.float32)

    def sto(obs, rng):
        return det(obs) + 0.01 * rng.standard_normal((len(obs), ACT))

    return Expert(obs_dim, ACT, low, -low, det, sto, v_o, source=f"const{value}")


def test_the_corrected_expert_adds_the_offset_in_the_climb_only_and_clips():
    base = _const_expert(0.9)
    a = np.full(ACT, 0.3)
    ex = offset_expert(base, ClimbOffset(a, -a, WINDOW), MIRROR)
    obs = _obs([-0.55, -0.95, -1.2], [-0.95, -0.95, -1.2], [1, 1, 1], [0, 0, 0])
    act = ex.act(obs)
    np.testing.assert_allclose(act[0], 1.0)  # 0.9 + 0.3 clipped to the bound
    np.testing.assert_allclose(act[1], 0.6, atol=1e-6)
    np.testing.assert_array_equal(act[2:], base.act(obs[2:]))
    assert np.abs(ex.sample(obs, np.random.default_rng(0))[1] - 0.6).max() < 0.1
    assert ex.actor is None and ex.meta["climb_offset"]["hold"] == 1.05
    zero = offset_expert(base, ClimbOffset(np.zeros(ACT), np.zeros(ACT), WINDOW), MIRROR)
    np.testing.assert_array_equal(zero.act(obs), base.act(obs))
    # gated on V_o (here the row's first observation value)
    valued = _const_expert(0.0, v_o=lambda o: np.asarray(o)[:, 0])
    obs_v = obs.copy()
    obs_v[:, 0] = [0.0, 5.0, 0.0]
    gated = offset_expert(valued, ClimbOffset(a, -a, WINDOW, value_below=1.0), MIRROR).act(obs_v)
    np.testing.assert_allclose(gated[0], 0.3, atol=1e-6)
    np.testing.assert_array_equal(gated[1:], 0.0)
    with pytest.raises(ChunkRLError, match="no value function"):
        offset_expert(base, ClimbOffset(a, a, WINDOW, value_below=1.0), MIRROR)
    with pytest.raises(ChunkRLError, match="observing 65"):
        offset_expert(_const_expert(0.0, OBS_DIM), ClimbOffset(a, a, WINDOW), MIRROR)
    with pytest.raises(ChunkRLError, match="actions"):
        offset_expert(base, ClimbOffset(a[:5], a[:5], WINDOW), MIRROR)
    with pytest.raises(ValueError, match="hold"):
        ClimbOffset(a, a, ClimbSwitchConfig())
    with pytest.raises(ValueError, match="finite"):
        ClimbOffset(a, a[:3], WINDOW)
    with pytest.raises(ValueError, match="2 nu"):
        ClimbOffset.from_vector(np.zeros(5), WINDOW, ACT)
    off = ClimbOffset.from_vector(np.r_[a, -a], WINDOW, ACT)
    np.testing.assert_array_equal(off.after, -a)
    assert not off.has_gains and off.to_vector().size == 2 * ACT and off.to_vector(gains=True).size == 4 * ACT
    g = np.full(ACT, 0.5)
    ex = offset_expert(base, ClimbOffset(0 * a, 0 * a, WINDOW, g, None), MIRROR)
    np.testing.assert_allclose(ex.act(obs)[0], 1.0)  # 0.9 x 1.5 clipped
    np.testing.assert_allclose(ex.act(obs)[1:], base.act(obs[1:]))


def test_an_offset_directory_loads_as_an_expert_on_its_bases_body(tmp_path):
    from chunkrl.runtime.build import policy_body

    base_dir = shipped_expert_dir("humanoid")
    a = np.linspace(-0.1, 0.1, ACT)
    write_offset(tmp_path / "g", base_dir, ClimbOffset(a, 0.5 * a, WINDOW, None, a), {"iteration": 3})
    np.testing.assert_array_equal(read_offset(tmp_path / "g")[1].after_gain, a)
    write_offset(tmp_path / "off", base_dir, ClimbOffset(a, 0.5 * a, WINDOW), {"iteration": 3})
    assert "approach_gain" not in json.loads((tmp_path / "off" / "offset.json").read_text())
    base_path, off = read_offset(tmp_path / "off")
    assert base_path == base_dir and off.window == WINDOW and not off.has_gains
    np.testing.assert_array_equal(off.after, 0.5 * a)
    ex, base = load_expert(tmp_path / "off"), load_expert(base_dir)
    obs = _obs([-0.55, -1.2], [-0.95, -1.2], [0, 1], [1, 0])
    np.testing.assert_allclose(ex.act(obs)[0], np.clip(base.act(obs)[0] + MIRROR.act(a), -1, 1), atol=1e-6)
    np.testing.assert_array_equal(ex.act(obs)[1], base.act(obs)[1])  # the same batch: to the bit
    assert policy_body(tmp_path / "off") == policy_body(base_dir)
    spec = json.loads((tmp_path / "off" / "offset.json").read_text())
    del spec["after"]
    (tmp_path / "off" / "offset.json").write_text(json.dumps(spec))
    with pytest.raises(ChunkRLError, match="missing \\['after'\\]"):
        load_expert(tmp_path / "off")
    (tmp_path / "off" / "offset.json").write_text(json.dumps({**spec, "after": [0.1] * ACT, "hold": None}))
    with pytest.raises(ChunkRLError, match="hold"):
        load_expert(tmp_path / "off")


def test_replayed_candidates_do_not_depend_on_their_batch_neighbours():
    """replay_offsets on the shipped expert's climbs: the zero offset gives each climb its walk's outcome again; a
    candidate's results are the same alone and beside others, in a batch of another size; a large offset changes
    them."""
    expert = shipped_expert_dir("humanoid") / "model.zip"
    model = PPO.load(expert, device="cpu")
    _, env = expert_batch(str(expert), 5, 12, 999)
    climbs = collect(model, env, BIG_STEP_DZ, 500)
    env.close()
    truth = np.array([c["outcome"] == "passed" for c in climbs])
    assert truth.any() and not truth.all()
    rng = np.random.default_rng(0)
    thetas = np.stack([np.zeros(4 * ACT), rng.normal(0, 0.05, 4 * ACT), np.r_[np.full(2 * ACT, 0.6), np.zeros(2 * ACT)]])
    _, big = expert_batch(str(expert), 5, 2 * len(climbs) + 3, 1)
    big.reset()
    together = replay_offsets(model, big, climbs, thetas, WINDOW, MIRROR, 200)
    big.close()
    _, small = expert_batch(str(expert), 5, 5, 2)
    small.reset()
    alone = replay_offsets(model, small, climbs, thetas[1:2], WINDOW, MIRROR, 200)
    small.close()
    np.testing.assert_array_equal(together[0], truth)
    np.testing.assert_array_equal(together[1], alone[0])
    assert together[2].sum() < truth.sum()  # +0.6 on every joint through the climb is no way up
    # with the return over the whole horizon and a gate on V_o: the passes are the same as without the return, and the
    # gate that nothing passes leaves the walk's own outcomes
    _, small = expert_batch(str(expert), 5, 40, 3)
    small.reset()
    passed, ret = replay_offsets(model, small, climbs, thetas[:2], WINDOW, MIRROR, 200, with_return=True)
    np.testing.assert_array_equal(passed, together[:2])
    assert ret.shape == (2, len(climbs)) and (ret[0][truth].mean() > ret[0][~truth].mean())
    shut = replay_offsets(model, small, climbs, thetas[2:], WINDOW, MIRROR, 200, value_below=-1e9)
    small.close()
    np.testing.assert_array_equal(shut[0], truth)
    with pytest.raises(ValueError, match="thetas"):
        replay_offsets(model, small, climbs, np.zeros((1, 5)), WINDOW, MIRROR, 10)
