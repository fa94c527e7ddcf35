"""Pour-v0 for RLlib (Ray's distributed RL; ``pip install "pour-env[rllib]"``), batched in every worker.

RLlib builds the envs inside its workers, where nothing imported ``pour_env``: a ``register_env`` creator
calling ``gym.make("Pour-v0")`` fails there (the id is not registered). :func:`register` registers a creator
that imports the package in the worker, and builds :class:`pour_env.vector.PourVectorEnv` (all of a worker's
envs in one compiled batch) when RLlib asks for ``num_envs`` of them, which it does with
``gym_env_vectorize_mode="vector_entry_point"``::

    from ray.rllib.algorithms.ppo import PPOConfig
    from pour_env.rllib import register

    config = (
        PPOConfig()
        .environment(register(), env_config={"randomize": "default", "frame_skip": 5})  # Pour-v0's kwargs
        .env_runners(num_env_runners=2, num_envs_per_env_runner=32, gym_env_vectorize_mode="vector_entry_point")
    )
    algo = config.build_algo()
    algo.train()

``env_config`` holds Pour-v0's keyword arguments (``gym.make("Pour-v0", **env_config)``). Without
``vector_entry_point`` RLlib steps single envs one by one in Python (its default ``"sync"``), which is
correct but slower. Ray is imported only here, when :func:`register` is called: ``import pour_env`` never
imports it.
"""

from __future__ import annotations

from pour_env import ENV_ID, VARIANTS

NAME = "pour_env:Pour-v0"
"""The name :func:`register` gives by default (the string RLlib's ``environment()`` then takes)."""


def make(env_config: dict, env_id: str = ENV_ID):
    """The env of an RLlib worker: ``gym.make(env_id, **env_config)``, or with ``num_envs`` in ``env_config`` (what
    RLlib passes in vector_entry_point mode) a :class:`pour_env.vector.PourVectorEnv` of that many envs."""
    import gymnasium as gym

    import pour_env  # noqa: F401  (registers the ids in this worker)

    kwargs = dict(env_config)  # RLlib's EnvContext is a dict with the worker's index on the side
    n = kwargs.pop("num_envs", None)
    if n is None:
        return gym.make(env_id, **kwargs)
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def register(name: str = NAME, env_id: str = ENV_ID) -> str:
    """Register ``env_id`` (Pour-v0 or one of its variants, e.g. PourHard-v0) with Ray Tune's registry under
    ``name`` for RLlib's workers (:func:`make`); returns ``name``."""
    import functools

    from ray.tune.registry import register_env

    if env_id not in VARIANTS:
        raise ValueError(f"unknown env id {env_id!r}; pour_env registers {list(VARIANTS)}")
    register_env(name, functools.partial(make, env_id=env_id))
    return name
