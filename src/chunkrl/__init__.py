"""chunkrl: chunk-based (state-and-time-indexed) policies learned from single-step experts.

Importing the package registers its gymnasium ids (``chunkrl/Pendulum-v1``,
``chunkrl/PointMass-v0``).
"""

from chunkrl.envs import register_envs

register_envs()

__version__ = "0.1.0"
