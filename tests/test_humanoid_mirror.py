"""The humanoid's mirror maps (envs/humanoid_stones/mirror.py) against the simulator itself."""

import mujoco
import numpy as np
import pytest

from chunkrl.envs.humanoid_stones.env import HumanoidStonesEnv
from chunkrl.envs.humanoid_stones.mirror import humanoid_mirror, mirror_qpos_qvel, partner


def _mirror_env(src: HumanoidStonesEnv, dst: HumanoidStonesEnv) -> None:
    """Put ``dst`` in the mirror image of ``src``'s state: body, stones, task counters."""
    m = src.model
    row = src.task.get_row(0)
    row["top"][:, 1] *= -1
    row["tilt"][:, 0] *= -1  # rotation about x: the mirror turns it the other way
    row["stone_yaw"] *= -1
    row["stone_pos"][:, 1] *= -1
    row["stone_quat"] *= (1, -1, 1, -1)
    dst.task.set_row(0, row)
    d, s = dst.data, src.data
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:] = mirror_qpos_qvel(m, s.qpos, s.qvel)
    d.mocap_pos[:] = s.mocap_pos * (1, -1, 1)
    d.mocap_quat[:] = s.mocap_quat * (1, -1, 1, -1)
    mujoco.mj_forward(m, d)
    dst.physics.load(0, d)
    dst.physics.warmstart[0] = mirror_qpos_qvel(m, s.qpos, src.physics.warmstart[0])[1]


def test_partner_names():
    assert partner("right_knee") == "left_knee" and partner("left_hip_x") == "right_hip_x"
    assert partner("abdomen_z") == "abdomen_z"


@pytest.mark.parametrize("level,behind", [(1, False), (5, False), (5, True)])
def test_mirrored_state_gives_mirrored_observation_and_trajectory(level, behind):
    a_env = HumanoidStonesEnv(curriculum_level=level, observe_behind=behind)
    b_env = HumanoidStonesEnv(curriculum_level=level, observe_behind=behind)
    mirror = humanoid_mirror(a_env.model, observe_behind=behind)
    assert mirror.obs_perm.shape == a_env.observation_space.shape
    rng = np.random.default_rng(level)
    obs, _ = a_env.reset(seed=3)
    b_env.reset(seed=3)
    for _ in range(25):  # off the symmetric start: a tilted, moving body, feet on and off stones
        obs, *_ = a_env.step(rng.uniform(-0.4, 0.4, a_env.model.nu))
    assert abs(obs[2]) > 1e-3 and abs(obs[4]) > 1e-3, "the check needs a lateral velocity and a roll"
    # Both observations from sensors of the current state (after a step they are those of the
    # last substep's start, as mj_step computes them before integrating).
    mujoco.mj_forward(a_env.model, a_env.data)
    a_env.physics.load(0, a_env.data, warmstart=False)
    obs = a_env.task.observe(a_env.physics)[0]
    _mirror_env(a_env, b_env)
    b_obs = b_env.task.observe(b_env.physics)[0]
    np.testing.assert_allclose(b_obs, mirror.obs(obs), atol=1e-9)
    # The maps are involutions; a wrong sign or a swapped pair breaks one of these.
    np.testing.assert_array_equal(mirror.obs(mirror.obs(obs)), obs)
    a = rng.uniform(-1, 1, a_env.model.nu)
    np.testing.assert_array_equal(mirror.act(mirror.act(a)), a)
    # Mirrored torques on the mirrored body: the mirror image of the trajectory (the body and
    # its contacts are symmetric), observations, rewards and terminations alike.
    for t in range(20):
        a = rng.uniform(-0.4, 0.4, a_env.model.nu)
        obs, r, fell, _, _ = a_env.step(a)
        b_obs, rb, b_fell, _, _ = b_env.step(mirror.act(a))
        np.testing.assert_allclose(b_obs, mirror.obs(obs), atol=1e-6, err_msg=f"step {t}")
        assert rb == pytest.approx(r, abs=1e-6) and b_fell == fell
        if fell:
            break


def test_a_wrong_map_is_caught():
    """The simulator check above would fail on a map with one sign wrong (here the roll's)."""
    a_env, b_env = HumanoidStonesEnv(curriculum_level=1), HumanoidStonesEnv(curriculum_level=1)
    mirror = humanoid_mirror(a_env.model)
    rng = np.random.default_rng(0)
    obs, _ = a_env.reset(seed=1)
    b_env.reset(seed=1)
    for _ in range(25):
        obs, *_ = a_env.step(rng.uniform(-0.4, 0.4, a_env.model.nu))
    mujoco.mj_forward(a_env.model, a_env.data)
    a_env.physics.load(0, a_env.data, warmstart=False)
    obs = a_env.task.observe(a_env.physics)[0]
    _mirror_env(a_env, b_env)
    np.testing.assert_allclose(b_env.task.observe(b_env.physics)[0], mirror.obs(obs), atol=1e-9)
    wrong = mirror.obs(obs).copy()
    wrong[4] *= -1
    assert np.abs(b_env.task.observe(b_env.physics)[0] - wrong).max() > 1e-3
