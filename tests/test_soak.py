"""Soak (issue 8, item 5): 10^6 vector-env steps with random actions and randomised scenarios,
no error and flat memory (benchmarks/soak.py does the run and checks the invariants every call).

RSS bound: MAX_GROWTH_MB = 8 MB between the end of the warm-up and the end of the run.
The batch's whole state is about 1 kB per env (state, controller, plant, task and
episode rows, observation), so anything that grows with the run shows up far above the
bound: one leaked 56-byte Python object per env-step is 56 MB over 10^6 steps, one
leaked scenario (a few kB: two PourParams, the state row, a dict) per episode is
~20 MB over the ~7000 episodes. Below the bound is only allocator noise (pymalloc
arenas of 256 kB - 1 MB, glibc's trimming); the measured growth on the reference run
was 0.01 MB (RSS 196.1 -> 196.2 MB, 19 s on a loaded 2-core machine).
"""

import pytest

from benchmarks import soak

MAX_GROWTH_MB = 8.0


def test_soak_smoke():
    """A short run of the same code (keeps the benchmark from rotting; not a memory check)."""
    res = soak.run(steps=20_000, num_envs=64, seed=1, max_episode_steps=100)
    assert res["steps"] >= 20_000 and res["episodes"] > 0 and res["truncated"] > 0
    assert res["out_of_domain"] >= res["calls"] // soak.KICK_EVERY  # the forced out-of-domain endings
    assert res["rss_after_warmup_mb"] is not None and res["rss_end_mb"] > 0


@pytest.mark.slow
def test_soak_a_million_steps_flat_memory():
    res = soak.run(steps=1_000_000, num_envs=256, seed=0)
    print("\n" + soak.report(res))
    assert res["steps"] >= 1_000_000
    assert res["episodes"] > 1000 and res["overpour"] > 0 and res["truncated"] > 0 and res["out_of_domain"] > 100
    assert res["rss_growth_mb"] < MAX_GROWTH_MB, soak.report(res)
    assert res["rss_slope_mb_per_1e6_steps"] < MAX_GROWTH_MB, soak.report(res)
