"""``pour bench``: speed and memory of Pour-v0 next to Gymnasium's own envs, measured back to back.

Figures: single-env steps/s through ``gym.make`` (random actions pre-sampled for
every env alike) next to Acrobot-v1 and Pendulum-v1; PourVectorEnv env-steps/s at
N = 1, 64, 1024 next to CartPoleVectorEnv; batched pid_gains episodes per second;
the reference solver's real-time factor; the fast integrator's energy drift;
memory per env; the cold start of a new process; the torch rollouts (pour_env.torch) next to
the numba path on the same batch, on the CPU and on a GPU when there is one; PPO's training throughput
with the shipped w3 recipe next to the same PPO on CartPole-v1.

``pour bench --against TREE`` compares this pour-env with another source tree (an older checkout, say) on the
figures a change to the kernels moves: the vector env's throughput and the empty-cache cold start, each tree in
a new process of its own, alternating, so that both see the same machine load.
"""

from __future__ import annotations

import math
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

VECTOR_SIZES = (1, 64, 1024)


def _steps_per_s(env, n_steps: int, seed: int = 0) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(n_steps)]
    for a in actions[:200]:  # warm-up (compilation, caches)
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    t0 = time.perf_counter()
    for a in actions:
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    return n_steps / (time.perf_counter() - t0)


def _vector_steps_per_s(venv, n_calls: int, seed: int = 0) -> float:
    venv.reset(seed=seed)
    venv.action_space.seed(seed)
    actions = [venv.action_space.sample() for _ in range(n_calls)]
    for a in actions[:5]:
        venv.step(a)
    t0 = time.perf_counter()
    for a in actions:
        venv.step(a)
    return n_calls * venv.num_envs / (time.perf_counter() - t0)


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


_COLD_START = (
    "import time; t0 = time.perf_counter(); import gymnasium as gym, numpy as np, pour_env; "
    "env = gym.make('Pour-v0'); env.reset(seed=0); t1 = time.perf_counter(); "
    "env.step(np.zeros(1, np.float32)); t2 = time.perf_counter(); "
    "venv = gym.make_vec('Pour-v0', num_envs=128); venv.reset(seed=0); venv.step(np.zeros((128, 1), np.float32)); "
    "t3 = time.perf_counter(); print(t1 - t0, t2 - t1, t3 - t2)"
)
"""A new process: import and reset a scalar env, its first step, then a 128-env vector env's reset and first step."""
_COMPILE_EVENTS = (
    "import json, time; from numba.core import event\n"
    "phase, events, open_ = ['import and reset'], [], {}\n"
    "class Timer(event.Listener):\n"
    "    def on_start(self, e): open_[id(e.data['dispatcher']), str(e.data['args'])] = time.perf_counter(), len(open_)\n"
    "    def on_end(self, e):\n"
    "        key = id(e.data['dispatcher']), str(e.data['args'])\n"
    "        t0, depth = open_.pop(key); f = e.data['dispatcher'].py_func\n"
    "        events.append([phase[0], f.__module__ + '.' + f.__qualname__, depth, time.perf_counter() - t0])\n"
    "event.register('numba:compile', Timer())\n"
    "import gymnasium as gym, numpy as np, pour_env\n"
    "env = gym.make('Pour-v0'); env.reset(seed=0); phase[0] = 'first step'; env.step(np.zeros(1, np.float32))\n"
    "phase[0] = 'vector env'; venv = gym.make_vec('Pour-v0', num_envs=128); venv.reset(seed=0)\n"
    "venv.step(np.zeros((128, 1), np.float32)); print(json.dumps(events))"
)
""":data:`_COLD_START`'s sequence with numba's compile events recorded: [phase, function, depth, seconds] each,
a function's seconds including those of what it compiles for itself (depth + 1)."""


def _child(code: str, args=(), env: dict | None = None, what: str = "") -> str:
    """stdout of ``python -c code args`` in a new process (``env``: its environment), run in an empty folder (``-c``
    puts the folder first on the path). A failure raises ``ChildFailed`` with the end of the child's stderr."""
    import tempfile

    with tempfile.TemporaryDirectory() as empty:
        cmd = [sys.executable, "-c", code, *map(str, args)]
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=empty)
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise ChildFailed(f"{what or 'a benchmark process'} failed (exit status {out.returncode}): {last}")
    return out.stdout


class ChildFailed(RuntimeError):
    """A benchmark's child process failed."""


def _cold_start(empty_cache: bool, env: dict, what: str = "") -> dict:
    """:data:`_COLD_START`'s times [s], with numba's on-disk cache as it is (warm after the run's own calls) or
    empty (a fresh install: every kernel the two envs need compiles); ``env`` the process's environment."""
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        env = {**env, "NUMBA_CACHE_DIR": cache} if empty_cache else env
        out = _child(_COLD_START, env=env, what=what)
    import_s, first_step_s, vector_s = (float(v) for v in out.split())
    return {
        "import_and_reset_s": import_s,
        "first_step_s": first_step_s,
        "vector_first_step_s": vector_s,
        "total_s": import_s + first_step_s + vector_s,
    }


def compile_events() -> list:
    """:data:`_COMPILE_EVENTS` in a new process with an empty numba cache."""
    import json
    import tempfile

    env = _tree_env(_this_tree())
    with tempfile.TemporaryDirectory() as cache:
        return json.loads(_child(_COMPILE_EVENTS, env={**env, "NUMBA_CACHE_DIR": cache}))


def report_compile_events(events: list, top: int = 6) -> str:
    """Per phase of the cold start: its compile time (the depth-0 events) and the functions that took longest,
    their callees' compiles included."""
    lines = []
    for phase in dict.fromkeys(e[0] for e in events):
        longest = sorted((e for e in events if e[0] == phase), key=lambda e: -e[3])
        total = sum(e[3] for e in longest if e[2] == 0)
        lines.append(f"{phase}: {total:.2f} s compiling")
        lines += [f"  {'  ' * depth}{name}  {seconds:.2f} s" for _, name, depth, seconds in longest[:top]]
    return "\n".join(lines)


_VECTOR_RATE = (
    "import sys, time, pour_env; from pour_env.vector import PourVectorEnv; "
    "n, calls = int(sys.argv[1]), int(sys.argv[2]); venv = PourVectorEnv(n, max_episode_steps=1500); "
    "venv.reset(seed=0); venv.action_space.seed(0); acts = [venv.action_space.sample() for _ in range(calls)]; "
    "[venv.step(a) for a in acts[:20]]; best = 0.0\n"
    "for _ in range(3):\n t0 = time.perf_counter(); [venv.step(a) for a in acts]; "
    "best = max(best, calls * n / (time.perf_counter() - t0))\n"
    "print(best); print(pour_env.__file__)"
)
"""A new process: PourVectorEnv(n)'s env-steps/s, the best of three timings of ``calls`` steps (random actions),
then the pour_env it imported."""
AGAINST_SIZES = {64: 4000, 1024: 500}
"""The vector env sizes ``--against`` times, and the steps each timing takes."""


def _this_tree() -> pathlib.Path:
    """The folder holding the pour_env this process runs (a source tree, or site-packages)."""
    import pour_env

    return pathlib.Path(pour_env.__file__).resolve().parents[1]


def _tree_env(tree: pathlib.Path) -> dict:
    """This process's environment with ``tree`` first on PYTHONPATH (unchanged where ``tree`` is a site-packages
    folder, an installed pour-env, which a new process imports anyway)."""
    import site

    sites = {pathlib.Path(p).resolve() for p in [*site.getsitepackages(), site.getusersitepackages()]}
    if tree in sites:
        return dict(os.environ)
    rest = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": str(tree) + (os.pathsep + rest if rest else "")}


def against(tree: pathlib.Path, pairs: int, cold: bool = True) -> dict:
    """``tree`` (another pour-env source tree) and this one, ``pairs`` times in alternating order (against, this,
    this, against, ...): each tree's vector env-steps/s at AGAINST_SIZES (:data:`_VECTOR_RATE`: the best of three
    timings) and, with ``cold``, its empty-cache cold start (:data:`_COLD_START`), in new processes with that tree
    first on the path (and this process's environment, OMP_WAIT_POLICY included). A failure of the other tree's
    process is a UserError."""
    from rich.console import Console
    from rich.progress import track

    from pour_env.cli import UserError

    trees = {"against": tree.resolve(), "this": _this_tree()}
    res = {
        "trees": {k: str(v) for k, v in trees.items()},
        "imported": {k: [] for k in trees},
        "vector": {k: {} for k in trees},
        "cold": {k: [] for k in trees},
    }
    envs = {k: _tree_env(v) for k, v in trees.items()}  # numba caches by source path: the trees' caches apart
    order = ["against", "this"]
    for _ in track(range(pairs), description="alternating pairs", transient=True, console=Console(stderr=True)):
        for k in order:
            what = f"--against {tree}: its pour_env" if k == "against" else f"this tree's pour_env ({trees[k]})"
            try:
                for n, calls in AGAINST_SIZES.items():
                    rate, imported = _child(_VECTOR_RATE, (n, calls), envs[k], what=what).rstrip("\n").split("\n")[-2:]
                    if not pathlib.Path(imported).resolve().is_relative_to(trees[k]):
                        raise ChildFailed(f"{what}: the process imported {imported} instead")
                    res["imported"][k].append(imported)
                    res["vector"][k].setdefault(str(n), []).append(float(rate))
                if cold:
                    res["cold"][k].append(_cold_start(empty_cache=True, env=envs[k], what=what))
            except ChildFailed as e:
                if k == "against":
                    raise UserError(str(e)) from None
                raise
        order.reverse()
    return res


def report_against(res: dict) -> str:
    """The ``--against`` figures: per tree the range and mean over the pairs, and in how many pairs this tree was
    the higher (throughput) or the faster (cold start)."""
    v, c = res["vector"], res["cold"]
    lines = [f"this tree: {res['trees']['this']}", f"against:   {res['trees']['against']}"]
    for n in v["this"]:
        a, b = np.array(v["against"][n]), np.array(v["this"][n])
        lines.append(
            f"PourVectorEnv N={n:>5} [M env-steps/s, best of 3]: against {a.min() / 1e6:.2f}-{a.max() / 1e6:.2f} "
            f"(mean {a.mean() / 1e6:.2f}), this {b.min() / 1e6:.2f}-{b.max() / 1e6:.2f} (mean {b.mean() / 1e6:.2f}); "
            f"this higher in {int((b > a).sum())} of {len(a)} pairs"
        )
    if c["this"]:
        a, b = (np.array([x["total_s"] for x in c[k]]) for k in ("against", "this"))
        lines.append(
            f"empty-cache cold start [s]: against {a.min():.1f}-{a.max():.1f}, this {b.min():.1f}-{b.max():.1f}; "
            f"this faster in {int((b < a).sum())} of {len(a)} pairs"
        )
        for k in ("against", "this"):
            parts = ("import_and_reset_s", "first_step_s", "vector_first_step_s")
            mean = {p: np.mean([x[p] for x in c[k]]) for p in parts}
            lines.append(
                f"  {k}: import+reset {mean[parts[0]]:.2f} s, first step {mean[parts[1]]:.2f} s, a 128-env vector "
                f"env's first step {mean[parts[2]]:.2f} s (means)"
            )
    return "\n".join(lines)


def run(quick: bool = False) -> dict:
    import gymnasium as gym
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    import pour_env  # noqa: F401  (registers Pour-v0)
    from baselines.paper import paper_controller_row
    from pour_env import model, sim, task
    from pour_env.control import PAPER_GAINS
    from pour_env.params import PAPER
    from pour_env.reference import reference_solve
    from pour_env.vector import PourVectorEnv

    n_single = 5_000 if quick else 30_000
    res: dict = {"quick": quick}
    res["single_steps_per_s"] = _steps_per_s(gym.make("Pour-v0"), n_single)
    res["acrobot_steps_per_s"] = _steps_per_s(gym.make("Acrobot-v1"), n_single)
    res["pendulum_steps_per_s"] = _steps_per_s(gym.make("Pendulum-v1"), n_single)
    step_time = 0.01
    res["single_sim_s_per_wall_s"] = res["single_steps_per_s"] * step_time

    res["vector_steps_per_s"], res["cartpole_vector_steps_per_s"] = {}, {}
    for n in VECTOR_SIZES:
        calls = max(20, (200_000 if not quick else 40_000) // n)
        res["vector_steps_per_s"][str(n)] = _vector_steps_per_s(PourVectorEnv(n, max_episode_steps=1500), calls)
        res["cartpole_vector_steps_per_s"][str(n)] = _vector_steps_per_s(CartPoleVectorEnv(n), calls)

    n_pop = 256 if quick else 1024
    venv = PourVectorEnv(n_pop, action_mode="pid_gains", randomize="default")
    gains = np.tile(PAPER_GAINS, (n_pop, 1))
    venv.reset(seed=0)
    venv.rollout_gains(gains)  # warm-up
    venv.reset(seed=0)
    t0 = time.perf_counter()
    venv.rollout_gains(gains)
    wall = time.perf_counter() - t0
    steps = venv.core.summaries[:, task.S_STEPS].sum()
    res["rollouts_per_s"] = n_pop / wall
    res["rollout_steps_per_s"] = float(steps / wall)

    p = PAPER
    K = paper_controller_row(p)
    x0 = sim.initial_state(p)
    t0 = time.perf_counter()
    reference_solve(p, x0, 30.0, K=K)
    ref_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.simulate(p, x0, K, 30.0, dt=0.01, n_sub=1)
    fast_wall = time.perf_counter() - t0
    res["reference_real_time_factor"] = 30.0 / ref_wall
    res["paper_30s_reference_wall_s"] = ref_wall
    res["paper_30s_fast_wall_s"] = fast_wall

    pc = p.replace(c=0.0)
    xe = sim.initial_state(pc, q=(-math.pi / 2 + 0.1, 0.1, 0.05, 0.1), dq=(0.0, 0.0, 0.0, 0.0))
    tr = sim.simulate(pc, xe, np.zeros(sim.N_CTRL), 10.0, dt=0.01, n_sub=1, pid="open_loop")
    E = np.array([sum(model.mechanical_energy(x[:4], x[4:8], x[sim.HS], pc)) for x in tr.X])
    res["fast_energy_drift_rel_10s"] = float(np.ptp(E) / abs(E[0]))

    before = _rss_mb()
    big = PourVectorEnv(4096, max_episode_steps=1500)
    big.reset(seed=0)
    for _ in range(3):
        big.step(big.action_space.sample())
    res["memory_per_env_kb"] = (_rss_mb() - before) * 1024 / 4096
    this = _tree_env(_this_tree())
    res["cold_start"] = _cold_start(empty_cache=False, env=this)
    res["cold_start_empty_cache"] = _cold_start(empty_cache=True, env=this)
    res["threads"] = int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1))
    res["torch"] = _torch_rollouts(quick)
    res["ppo_training"] = _ppo_training(quick)
    return res


def _torch_rollouts(quick: bool) -> dict | None:
    """Sampled-PID rollouts (paper's gains, default randomisation) of pour_env.torch against
    ``sim.advance_sampled_pid`` (numba, one thread) on the same batch: env-steps/s of each, their ratio and
    largest difference; with autograd (smoothed ratchet, forward and backward); on CUDA when available.
    None without torch."""
    try:
        import torch
    except ImportError:
        return None
    from pour_env import scenarios, sim
    from pour_env import torch as pt
    from pour_env.control import PAPER_GAINS, W3_RANGE

    n, steps = (256, 20) if quick else (1024, 100)
    rng = np.random.default_rng(0)
    scs = [scenarios.sample(rng, scenarios.DEFAULT_RANGES, {}) for _ in range(n)]
    X = np.stack([s.x0 for s in scs])
    K = np.stack([sim.controller_row(s.nominal, s.q_dt, PAPER_GAINS) for s in scs])
    P, Pc = np.stack([s.plant.as_array() for s in scs]), np.stack([s.nominal.as_array() for s in scs])
    Xn = X.copy()
    sim.advance_sampled_pid(Xn[:1], K[:1], P[:1], Pc[:1], 0.01, 1, *W3_RANGE)  # compiled before timing
    Xn = X.copy()
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.advance_sampled_pid(Xn, K, P, Pc, 0.01, 1, *W3_RANGE)
    numba_rate = n * steps / (time.perf_counter() - t0)
    out = {"envs": n, "steps": steps, "numba_env_steps_per_s": numba_rate, "devices": {}}
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        with torch.no_grad():
            pt.rollout(X[:8], K[:8], P[:8], Pc[:8], n_steps=2, device=device)  # warm-up
            t0 = time.perf_counter()
            Xt = pt.rollout(X, K, P, Pc, n_steps=steps, device=device)[-1].cpu().numpy()
            rate = n * steps / (time.perf_counter() - t0)
        Kg = torch.tensor(K, device=device, requires_grad=True)
        t0 = time.perf_counter()
        pt.rollout(X, Kg, P, Pc, n_steps=steps, ratchet="smooth")[-1, :, sim.QT].sum().backward()
        grad_rate = n * steps / (time.perf_counter() - t0)
        out["devices"][device] = {
            "name": torch.cuda.get_device_name() if device == "cuda" else "cpu",
            "env_steps_per_s": rate,
            "ratio_to_numba": rate / numba_rate,
            "max_abs_difference": float(np.abs(Xt - Xn).max()),
            "grad_env_steps_per_s": grad_rate,
        }
    out["torch_threads"] = torch.get_num_threads()
    return out


def _ppo_training(quick: bool) -> dict | None:
    """SB3 PPO's training throughput [env steps/s, rollouts and updates together] with ppo.yml's w3 recipe on its
    env (the batched SB3 VecEnv, as ``pour train`` builds it) next to the same PPO on CartPole-v1 (SB3's
    DummyVecEnv of as many envs, the same VecMonitor and VecNormalize; gSDE, for continuous actions only, off),
    one torch thread each, after one warm-up rollout. None without stable-baselines3 (the agents extra)."""
    import gymnasium as gym

    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize
    except ImportError:
        return None
    from agents.algos import get_algo, model_kwargs, normalize_kwargs
    from agents.train import config_entry, make_envs

    config = get_algo("ppo").config
    env_id, hp = config_entry(config, "w3")
    where = f"config {config}"
    kwargs = model_kwargs(hp, "ppo", 1, where)
    n_envs, per_rollout = hp["n_envs"], hp["n_envs"] * hp["n_steps"]
    timed = per_rollout * (1 if quick else 3)
    env_kwargs = {k: v for k, v in hp["env_kwargs"].items() if k != "action_mode"}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        pour = make_envs("w3", n_envs, 0, env_kwargs, normalize_kwargs(hp, where))
        cartpole = DummyVecEnv([lambda: gym.make("CartPole-v1")] * n_envs)
        cartpole.seed(0)
        cartpole = VecNormalize(VecMonitor(cartpole), gamma=kwargs["gamma"])
        discrete = {k: v for k, v in kwargs.items() if k not in ("use_sde", "sde_sample_freq")}
        discrete["policy_kwargs"] = {k: v for k, v in kwargs["policy_kwargs"].items() if k != "log_std_init"}
        rates = {}
        for name, venv, kw in [("pour", pour, kwargs), ("cartpole", cartpole, discrete)]:
            model = PPO("MlpPolicy", venv, seed=0, device="cpu", verbose=0, **kw)
            model.learn(per_rollout)  # warm-up: compilation, first allocations
            t0 = time.perf_counter()
            model.learn(timed, reset_num_timesteps=False)
            rates[name] = (model.num_timesteps - per_rollout) / (time.perf_counter() - t0)
            venv.close()
    finally:
        torch.set_num_threads(threads)
    return {
        "env": env_id,
        "n_envs": n_envs,
        "steps": timed,
        "env_steps_per_s": rates["pour"],
        "cartpole_env_steps_per_s": rates["cartpole"],
        "ratio": rates["pour"] / rates["cartpole"],
    }


def report(res: dict) -> str:
    lines = [
        f"single env (gym.make, random actions): {res['single_steps_per_s']:>12,.0f} steps/s "
        f"({res['single_sim_s_per_wall_s']:,.0f} simulated s per wall s)",
        f"  Acrobot-v1:                          {res['acrobot_steps_per_s']:>12,.0f} steps/s   "
        f"ratio {res['single_steps_per_s'] / res['acrobot_steps_per_s']:.2f}x",
        f"  Pendulum-v1:                         {res['pendulum_steps_per_s']:>12,.0f} steps/s   "
        f"ratio {res['single_steps_per_s'] / res['pendulum_steps_per_s']:.2f}x",
    ]
    for n, v in res["vector_steps_per_s"].items():
        c = res["cartpole_vector_steps_per_s"][n]
        lines.append(
            f"PourVectorEnv N={n:>5}: {v:>12,.0f} env-steps/s ({v * 0.01:,.0f} sim s/s)   "
            f"CartPoleVectorEnv {c:>12,.0f}   ratio {v / c:.3f}x"
        )
    lines += [
        f"pid_gains rollouts (batched, 15 s episodes): {res['rollouts_per_s']:,.0f} episodes/s "
        f"({res['rollout_steps_per_s']:,.0f} control steps/s)",
        f"reference solver (DOP853, rtol 1e-11): real-time factor {res['reference_real_time_factor']:.1f} "
        f"(paper 30 s in {res['paper_30s_reference_wall_s']:.3f} s; fast path {res['paper_30s_fast_wall_s']:.4f} s)",
        f"fast integrator energy drift (c = 0, 10 s, default 10 ms step): {res['fast_energy_drift_rel_10s']:.2e}",
        f"memory per env (N = 4096): {res['memory_per_env_kb']:.2f} kB",
    ]
    for key, what in [("cold_start", "cached kernels"), ("cold_start_empty_cache", "empty numba cache")]:
        c = res[key]
        lines.append(
            f"cold start (new process, {what}): import+reset {c['import_and_reset_s']:.2f} s, first step "
            f"{c['first_step_s']:.3f} s, then a 128-env vector env's first step {c['vector_first_step_s']:.3f} s "
            f"(total {c['total_s']:.2f} s)"
        )
    t = res.get("torch")
    if t is None:
        lines.append("torch rollouts: torch not installed (pip install 'pour-env[diff]')")
    else:
        lines.append(
            f"sampled-PID rollouts, {t['envs']} envs x {t['steps']} steps: numba (sim.advance_sampled_pid, "
            f"one thread) {t['numba_env_steps_per_s']:,.0f} env-steps/s"
        )
        for device, d in t["devices"].items():
            lines.append(
                f"  torch on {device} ({d['name']}, float64, {t['torch_threads']} threads): {d['env_steps_per_s']:,.0f} "
                f"env-steps/s, ratio {d['ratio_to_numba']:.4f}x, max |difference| {d['max_abs_difference']:.1e}; "
                f"with autograd (smoothed ratchet, forward + backward) {d['grad_env_steps_per_s']:,.0f} env-steps/s"
            )
    p = res.get("ppo_training")
    if p is None:
        lines.append("PPO training: stable-baselines3 not installed (pip install 'pour-env[agents]')")
    else:
        lines.append(
            f"PPO training (ppo.yml, {p['env']}, {p['n_envs']} envs, one torch thread): {p['env_steps_per_s']:,.0f} "
            f"env-steps/s   CartPole-v1 (the same PPO, DummyVecEnv) {p['cartpole_env_steps_per_s']:,.0f}   "
            f"ratio {p['ratio']:.2f}x"
        )
    return "\n".join(lines)


def add_command(sub) -> None:
    from pour_env.cli import count

    p = sub.add_parser("bench", help="speed and memory of Pour-v0 next to Gymnasium's envs")
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--quick", action="store_true", help="fewer steps (a smoke run, noisier figures)")
    p.add_argument(
        "--against",
        metavar="TREE",
        help="instead: compare with another pour-env source tree (the folder holding its pour_env/), alternating",
    )
    p.add_argument("--pairs", type=count("--pairs"), help="with --against: alternations (default 6)")
    p.add_argument("--no-cold", action="store_true", help="with --against: leave out the empty-cache cold start")
    p.add_argument(
        "--compile-events",
        action="store_true",
        help="instead: where an empty-cache cold start's compile time goes (numba's compile events)",
    )
    p.set_defaults(func=main)


def main(args) -> int:
    from pour_env.cli import UserError
    from pour_env.files import write_json

    if args.against is None and (args.pairs is not None or args.no_cold):
        raise UserError("--pairs and --no-cold go with --against")
    if args.quick and (args.against is not None or args.compile_events):
        raise UserError("--quick goes with the whole bench, not with --against or --compile-events")
    if args.against is not None and args.compile_events:
        raise UserError("--against and --compile-events are two runs: give one")
    if args.compile_events:
        res = {"compile_events": compile_events()}
        print(report_compile_events(res["compile_events"]))
    elif args.against is None:
        res = run(quick=args.quick)
        print(report(res))
    else:
        tree = pathlib.Path(args.against)
        if not (tree / "pour_env" / "__init__.py").is_file():
            raise UserError(f"--against {args.against}: must be a folder holding a pour_env/ package")
        res = against(tree, 6 if args.pairs is None else args.pairs, cold=not args.no_cold)
        print(report_against(res))
    if args.json:
        write_json(args.json, res)
    return 0
