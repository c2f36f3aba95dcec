"""Every hardline env id in Gymnasium's registry under the ``hardline/`` namespace.

Importing :mod:`hardline` registers them, as importing ``highway_env`` registers highway-env's
(Gymnasium 1.x has no plugin entry points), so::

    import gymnasium, hardline
    env = gymnasium.make("hardline/highway-v0", config={...})              # in this process
    envs = gymnasium.make_vec("hardline/highway-v0", num_envs=8, server="127.0.0.1:50051")

or, without importing hardline first, ``gymnasium.make("hardline:hardline/highway-v0", ...)``.
``make`` builds a :class:`hardline.gym.HardlineEnv` (one instance on an env-server),
``make_vec`` a :class:`hardline.gym.HardlineVectorEnv` (one batched handle) through the
``vector_entry_point``; keyword arguments (``server``, ``config``, ``seed``, ``token``,
``render_mode``) go to them. A highway-env config dict ports unchanged. The envs run in this
process (the native module), or on the env-server ``server`` names.
"""

from __future__ import annotations

import gymnasium

# The env-server registry's ids, in its order (`agent envs`); the tests check this list
# against a running server's ListEnvs so it cannot drift.
ENV_IDS = (
    "act-v0",
    "dvml-v0",
    "dvml-hallway-v0",
    "highway-v0",
    "highway-fast-v0",
    "racetrack-v0",
    "intersection-v0",
    "parking-v0",
    "bandit-v0",
    "bitflip-v0",
    "cartpole-v1",
    "pendulum-v1",
    "hazard-point-v0",
    "hazard-point-noisy-v0",
)

NAMESPACE = "hardline"


def register_envs() -> None:
    """Registers ``hardline/<id>`` for every id not registered yet (importing twice is a no-op)."""
    for env_id in ENV_IDS:
        gym_id = f"{NAMESPACE}/{env_id}"
        if gym_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=gym_id,
            entry_point="hardline.gym:HardlineEnv",
            vector_entry_point="hardline.gym:HardlineVectorEnv",
            kwargs={"env_id": env_id},
            # The server's env ends its own episodes (terminated / truncated): no TimeLimit.
            max_episode_steps=None,
        )
