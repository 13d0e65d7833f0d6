"""The tasks chunkrl ships (thesis §6.1), registered as gymnasium ids on import."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym

from chunkrl.errors import ChunkRLError


@dataclass(frozen=True)
class TaskSpec:
    """A task name as the CLI knows it, its gymnasium id, and its control rate."""

    name: str
    env_id: str
    control_hz: float
    """Control steps per simulated second (the executor's query-rate denominator)."""


TASKS: dict[str, TaskSpec] = {
    "pendulum": TaskSpec("pendulum", "chunkrl/Pendulum-v1", 20.0),
    "pointmass": TaskSpec("pointmass", "chunkrl/PointMass-v0", 10.0),
    "humanoid": TaskSpec("humanoid", "chunkrl/HumanoidStones-v0", 60.0),
}


def register_envs() -> None:
    """Register chunkrl's ids with gymnasium (idempotent)."""
    if "chunkrl/PointMass-v0" in gym.registry:
        return
    gym.register("chunkrl/Pendulum-v1", entry_point="chunkrl.envs.pendulum:make_pendulum")
    gym.register(
        "chunkrl/PointMass-v0",
        entry_point="chunkrl.envs.point_mass:PointMassEnv",
        max_episode_steps=None,  # the env truncates itself at the terrain's end (500 steps)
    )
    gym.register(
        "chunkrl/HumanoidStones-v0",
        entry_point="chunkrl.envs.humanoid_stones.env:HumanoidStonesEnv",
        max_episode_steps=None,  # the env truncates itself at 1000 steps
    )


def task_spec(task: str) -> TaskSpec:
    """Look up a task by CLI name; a one-line error lists the known ones."""
    if task not in TASKS:
        raise ChunkRLError(f"unknown task {task!r}; known tasks: {', '.join(sorted(TASKS))}")
    return TASKS[task]


def make_env(task: str | None = None, env_id: str | None = None, **kwargs) -> gym.Env:
    """Make a task's env by CLI name, or any gymnasium id (``env_id``)."""
    register_envs()
    if env_id is None:
        if task is None:
            raise ChunkRLError("give a task or a gymnasium env id")
        env_id = task_spec(task).env_id
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise ChunkRLError(f"cannot make env {env_id!r}: {exc}") from None


def control_hz(env: gym.Env) -> float:
    """Control steps per simulated second, from the env's metadata or its timestep."""
    base = env.unwrapped
    if hasattr(base, "dt"):
        return 1.0 / float(base.dt)
    fps = base.metadata.get("render_fps")
    if fps:
        return float(fps)
    raise ChunkRLError(f"cannot tell the control rate of {env.spec.id if env.spec else env}")
