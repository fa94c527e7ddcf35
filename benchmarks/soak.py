"""Soak run of the batched Pour-v0 (issue 8, item 5): many vector-env steps, random actions, randomised
scenarios; no error, and memory that stays flat.

    python -m benchmarks.soak                      # 10^6 env-steps: 256 envs x 3907 calls
    python -m benchmarks.soak --steps 200000 --num-envs 64 --json out/soak.json

Actions: a quarter of the envs draw uniform noise every step (partly beyond the
[-1, 1] box, which the env clips), a quarter play bang-bang with their own period,
a quarter hold a constant (often an extreme) that changes at random times, and a
quarter run the paper's PID (so that episodes also end in success or by the time
limit, not only by over-pouring). Scenarios:
the default randomisation plus the tank width and the fastest initial rates
(:data:`SOAK_RANGES`), every autoreset drawing a new one. The out-of-domain ending, which no
action in the box reaches (none in 443,863 episodes), is forced: every :data:`KICK_EVERY` calls
one running env's tank angle is set outside the model's domain (q_t = -2 rad), and that env must
end flagged out of domain with a finite reward and observation, then restart. After every call the run
checks that observations are finite and inside the space, rewards finite and
equal to the sum of their terms, levels inside [0, h_s0] and never rising within
an episode; a violation raises (the process exits 1 naming the step and env).

Memory: resident set size (psutil) at the start (before the env exists), after the
warm-up (first calls: compiled kernels loaded, worker threads started, buffers
allocated) and at the end, sampled ten times along the run. The growth reported,
and checked by tests/test_soak.py, is end minus after-warm-up, plus a least-squares
slope over the samples.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

SOAK_RANGES = {
    "target_mass": (0.15, 0.8),
    "h_s0": (0.12, 0.15),
    "c_scale": (0.5, 2.0),
    "m_t_scale": (0.8, 1.2),
    "R_scale": (0.8, 1.25),
    "dq_t0": (-1.0, 1.0),
    "dq_l0": (-1.0, 1.0),
}
"""The default randomisation, widened: tank width and initial rates (feasible: the smallest tank,
h_s0 = 0.12 m and R x 0.8, holds 1.88 kg, above the largest target)."""
WARMUP_CALLS = 50
KICK_EVERY = 25
"""Calls between two envs pushed out of the model's domain."""


def rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


class SoakError(AssertionError):
    pass


def run(
    steps: int = 1_000_000,
    num_envs: int = 256,
    seed: int = 0,
    max_episode_steps: int = 1500,
    samples: int = 10,
    progress: bool = False,
) -> dict:
    """Step a PourVectorEnv ``ceil(steps / num_envs)`` times; returns the figures (raises SoakError on a
    violated invariant)."""
    import gc

    from pour_env import task
    from pour_env.model import I_HS0
    from pour_env.sim import QT
    from pour_env.vector import PourVectorEnv

    gc.collect()
    rss_start = rss_mb()
    t_start = time.perf_counter()
    calls = max(1, math.ceil(steps / num_envs))
    venv = PourVectorEnv(num_envs, max_episode_steps=max_episode_steps, randomize=SOAK_RANGES)
    rng = np.random.default_rng(seed)
    obs, infos = venv.reset(seed=seed)
    space = venv.observation_space
    low, high = space.low, space.high
    n = num_envs
    from baselines.policy import IDPIDPolicy

    kind = np.arange(n) % 4  # 0 noise, 1 bang-bang, 2 constant, 3 the paper's PID
    pid_envs = np.flatnonzero(kind == 3)
    pid = IDPIDPolicy(step_time=venv.config.step_time)
    fresh = np.ones(n, dtype=bool)  # envs whose latest observation starts an episode
    period = rng.integers(1, 60, n)
    level = rng.choice([-1.0, 1.0, 0.0, 0.5, -0.5], n)
    h_prev = infos["h_s"].copy()
    done_prev = np.zeros(n, dtype=bool)
    stats = {"episodes": 0, "success": 0, "overpour": 0, "out_of_domain": 0, "truncated": 0}
    trace = []
    sample_every = max(1, (calls - WARMUP_CALLS) // samples)
    rss_warm = None
    t_warm = None
    a = np.empty((n, 1), dtype=np.float32)
    for k in range(calls):
        noise = rng.uniform(-1.3, 1.3, n)
        bang = np.where((k // period) % 2 == 0, -1.0, 1.0)
        change = rng.random(n) < 0.002
        level[change] = rng.choice([-1.0, 1.0, 0.0, 0.5, -0.5], int(change.sum()))
        a[:, 0] = np.where(kind == 0, noise, np.where(kind == 1, bang, level))
        if len(pid_envs):
            a[pid_envs] = pid.predict(obs[pid_envs], episode_start=fresh[pid_envs])[0]
        fresh = done_prev.copy()
        kicked = -1
        if k % KICK_EVERY == KICK_EVERY - 1 and not done_prev.all():
            kicked = int(rng.choice(np.flatnonzero(~done_prev)))
            venv.core.X[kicked, QT] = -2.0  # outside the domain: the step must end the episode, flagged
        obs, rewards, terminated, truncated, infos = venv.step(a)
        if kicked >= 0 and not (terminated[kicked] and infos["out_of_domain"][kicked]):
            raise SoakError(f"call {k}: env {kicked}, pushed out of the domain, did not end flagged out of domain")
        # invariants -----------------------------------------------------------------
        if not (np.isfinite(obs).all() and (obs >= low).all() and (obs <= high).all()):
            bad = np.flatnonzero(~(np.isfinite(obs) & (obs >= low) & (obs <= high)).all(axis=1))
            raise SoakError(f"call {k}: observation of envs {bad[:10].tolist()} non-finite or outside the space")
        if not np.isfinite(rewards).all():
            raise SoakError(
                f"call {k}: non-finite rewards at envs {np.flatnonzero(~np.isfinite(rewards))[:10].tolist()}"
            )
        terms = sum(infos["reward_terms"][t] for t in task.TERM_NAMES)
        if not np.allclose(rewards, terms, rtol=1e-12, atol=1e-12):
            raise SoakError(f"call {k}: rewards differ from the sum of their terms")
        h = infos["h_s"]
        h0 = venv.core.P[:, I_HS0]  # the plant's initial level, per env
        rising = ~done_prev & (h > h_prev)
        if rising.any() or (h < 0).any() or (h > h0).any():
            raise SoakError(
                f"call {k}: level rose or left [0, h_s0] at envs "
                f"{np.flatnonzero(rising | (h < 0) | (h > h0))[:10].tolist()}"
            )
        ended = (terminated | truncated) & ~done_prev
        stats["episodes"] += int(ended.sum())
        stats["success"] += int((infos["is_success"] & ended).sum())
        stats["overpour"] += int((infos["overpour"] & ended).sum())
        stats["out_of_domain"] += int((infos["out_of_domain"] & ended).sum())
        stats["truncated"] += int((truncated & ended).sum())
        h_prev = h.copy()
        done_prev = terminated | truncated
        # memory ---------------------------------------------------------------------
        if k + 1 == min(WARMUP_CALLS, calls):
            gc.collect()
            rss_warm, t_warm = rss_mb(), time.perf_counter()
            trace.append((k + 1, rss_warm))
        elif k + 1 > WARMUP_CALLS and ((k + 1 - WARMUP_CALLS) % sample_every == 0 or k + 1 == calls):
            trace.append((k + 1, rss_mb()))
            if progress:
                print(f"  {(k + 1) * n:>10,d} steps  RSS {trace[-1][1]:8.1f} MB", file=sys.stderr)
    wall = time.perf_counter() - t_start
    gc.collect()
    rss_end = rss_mb()
    venv.close()
    xs = np.array([c * n for c, _ in trace], dtype=float)
    ys = np.array([r for _, r in trace])
    slope = float(np.polyfit(xs, ys, 1)[0] * 1e6) if len(trace) >= 3 else 0.0
    steady = (calls - min(WARMUP_CALLS, calls)) * n
    return {
        "steps": calls * n,
        "num_envs": n,
        "calls": calls,
        "seed": seed,
        "max_episode_steps": max_episode_steps,
        "wall_time_s": wall,
        "steps_per_s": calls * n / wall,
        "steady_steps_per_s": steady / (time.perf_counter() - t_warm) if steady and t_warm else None,
        "rss_start_mb": rss_start,
        "rss_after_warmup_mb": rss_warm,
        "rss_end_mb": rss_end,
        "rss_growth_mb": rss_end - rss_warm,
        "rss_growth_total_mb": rss_end - rss_start,
        "rss_slope_mb_per_1e6_steps": slope,
        "rss_trace": trace,
        **stats,
        "threads": int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1)),
    }


def report(res: dict) -> str:
    return "\n".join(
        [
            f"steps            {res['steps']:,d} ({res['num_envs']} envs x {res['calls']:,d} calls)",
            f"wall time        {res['wall_time_s']:.1f} s ({res['steps_per_s']:,.0f} env-steps/s)",
            f"episodes         {res['episodes']:,d}: success {res['success']:,d}, over-pour {res['overpour']:,d}, "
            f"out of domain {res['out_of_domain']:,d}, truncated {res['truncated']:,d}",
            f"RSS start        {res['rss_start_mb']:.1f} MB",
            f"RSS after warmup {res['rss_after_warmup_mb']:.1f} MB",
            f"RSS end          {res['rss_end_mb']:.1f} MB",
            f"RSS growth       {res['rss_growth_mb']:+.2f} MB after warm-up ({res['rss_growth_total_mb']:+.2f} MB in all); "
            f"slope {res['rss_slope_mb_per_1e6_steps']:+.2f} MB per 10^6 steps",
        ]
    )


def add_command(sub) -> None:
    """``pour soak`` (register "benchmarks.soak" in pour_env.cli.COMMANDS to expose it)."""
    p = sub.add_parser("soak", help="long vector-env run: no error, flat memory")
    _arguments(p)
    p.set_defaults(func=main)


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=1_000_000, help="env-steps in all (default 10^6)")
    p.add_argument("--num-envs", type=int, default=256, help="envs stepped together (default 256)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--progress", action="store_true", help="print RSS along the run")


def main(args) -> int:
    from pour_env.cli import UserError
    from pour_env.files import write_json

    if args.steps < 1 or args.num_envs < 1:
        raise UserError(f"--steps {args.steps} and --num-envs {args.num_envs} must be >= 1")
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be an integer >= 0")
    res = run(args.steps, args.num_envs, args.seed, progress=args.progress)
    print(report(res))
    if args.json:
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m benchmarks.soak", description=__doc__.splitlines()[0])
    _arguments(parser)
    from pour_env.cli import UserError

    try:
        sys.exit(main(parser.parse_args()))
    except UserError as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        sys.exit(2)
