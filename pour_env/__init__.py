"""pour-env: robotic liquid pouring with sloshing suppression, as a Gymnasium environment.

``import pour_env`` registers ``Pour-v0``::

    import gymnasium as gym
    env = gym.make("Pour-v0")                       # action_mode="w3", observation="measured"
    env = gym.make("Pour-v0", action_mode="pid_gains", randomize="default")
"""

from gymnasium.envs.registration import register, registry

from pour_env.params import PAPER, PourParams

__version__ = "0.10.0"  # the one version: pyproject.toml reads it ([tool.setuptools.dynamic]), as does pour --version
ENV_ID = "Pour-v0"
"""Registered, as every id here, without a TimeLimit: the env truncates itself at its ``episode_time`` whatever
the frame_skip, which a registered step count would contradict as soon as ``gym.make`` changes the timing
(``gym.make(id, max_episode_steps=N)`` still adds one, for wrappers that read the spec; it can only shorten)."""

CYCLE_EPISODE_TIME = 20.0
"""The whole pour's time limit [s] (its registered ids, its comparison): the classical cycle controller
(baselines/cycle.py) is over after 5.2 s on average on its design scenarios, the paper's PID gains on the same
reference after 10.6 s on the nominal cycle (``pour tune --task cycle``, ``pour compare --task cycle``); on the
randomisation the paper's gains are slower (they need up to 31 s), and the table charges them for it."""

GAINS_ENV_ID = "PourGains-v0"
"""Pour-v0 with action_mode="pid_gains" (one decision per episode), for configs keyed by env id."""

VARIANTS = {
    ENV_ID: {},
    GAINS_ENV_ID: {"action_mode": "pid_gains"},
    "PourRandom-v0": {"randomize": "default", "frame_skip": 5},
    "PourRandomFull-v0": {"randomize": "default", "frame_skip": 5, "observation": "full"},
    "PourHard-v0": {
        "randomize": "hard",
        "frame_skip": 5,
        "observation": "load_cell",
        "sensor_noise": "robot",
        "sensor_delay": "robot",
    },
    "PourCycle-v0": {"task": "cycle", "observation": "load_cell", "episode_time": CYCLE_EPISODE_TIME},
    "PourCycleRandom-v0": {
        "task": "cycle",
        "observation": "load_cell",
        "episode_time": CYCLE_EPISODE_TIME,
        "randomize": "cycle",
        "frame_skip": 10,
    },
}
"""The benchmark's levels as env ids whose defaults carry their kwargs (README's table): the paper's task, the
pid_gains task, the default distribution at the shipped w3 agents' 50 ms agent steps with the joints measured
(their recipes in agents/hyperparams add reward weights and a longer training window), the same with the liquid
observed, and the hard level (the tank width +-10 % too, seen through a
load cell, every sensor a real robot's: docs/BENCHMARK.md); and the whole pour (``task="cycle"``: tilt from upright,
pour, return upright), its nominal scenario at 10 ms steps and its randomisation at 100 ms (the cycle's agent steps: slow moves, a
horizon of 200 steps), both with the load cell
(the poured mass tells when to turn back). Keyword arguments of ``gym.make`` override them."""

for _id, _kwargs in VARIANTS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point="pour_env.env:PourEnv",
            vector_entry_point="pour_env.vector:PourVectorEnv",
            kwargs=_kwargs,
        )

__all__ = [
    "CYCLE_EPISODE_TIME",
    "ENV_ID",
    "GAINS_ENV_ID",
    "VARIANTS",
    "PAPER",
    "PourParams",
    "__version__",
]
