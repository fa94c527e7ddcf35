"""The paper's Section 4: the ID+PID controller on the outpouring scenario, its Figures 3-12 and a summary.

``pour paper`` runs it. By default the PID (9) is continuous, as in the paper,
and the closed loop is integrated by the fast RK4 path at 1 ms; with
``control_period`` the PID is sampled and held like a policy in Pour-v0.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass

import numpy as np

from baselines.metrics import settling_time
from baselines.policy import GAIN_LABELS, describe_gains
from pour_env import sim
from pour_env.control import PAPER_GAINS, inverse_dynamics, pid_w3
from pour_env.evaluation import outflow_interruptions
from pour_env.params import PAPER, PourParams, poured_mass

PAPER_REPORTED = {"h_s_final": 0.1214, "m_p_final": 2.3785}
"""What Section 4 reports: final level [m] and final liquid mass [kg]."""


@dataclass
class PaperRun:
    traj: sim.Trajectory
    params: PourParams
    gains: tuple
    q_dt: float
    control_period: float | None


def paper_controller_row(p: PourParams = PAPER, gains=PAPER_GAINS) -> np.ndarray:
    """The paper's commands: hold the arm at (pi/2, -pi/2) and tilt the tank to q_dt = -1.5 eta_c0."""
    return sim.controller_row(p, -1.5 * p.eta_c0, gains)


def run(gains=PAPER_GAINS, t_end: float = 30.0, control_period: float | None = None, p: PourParams = PAPER) -> PaperRun:
    """Simulate Section 4 (continuous PID at 1 ms RK4 steps, or sampled every ``control_period`` [s])."""
    K = paper_controller_row(p, tuple(gains))
    x0 = sim.initial_state(p)
    if control_period is None:
        traj = sim.simulate(p, x0, K, t_end, dt=1e-3, n_sub=1, pid="continuous")
    else:
        n_sub = max(1, int(math.ceil(control_period / 0.01 - 1e-9)))  # RK4 steps of at most 10 ms, as Pour-v0
        traj = sim.simulate(p, x0, K, t_end, dt=control_period, n_sub=n_sub, pid="sampled")
    return PaperRun(traj, p, tuple(float(g) for g in gains), float(K[sim.K_QDT]), control_period)


def signals(run: PaperRun) -> dict[str, np.ndarray]:
    """Named time series of a run (SI units): angles, eta, levels, masses, w3 and u3."""
    X, p = run.traj.X, run.params
    K = paper_controller_row(p, run.gains)
    P = p.as_array()
    # sampled PID: w3[k] is the value held over the period that starts at t[k]
    w3 = np.array([pid_w3(x[sim.QT], x[sim.DQT], x[sim.Z], K[sim.K_QDT], K[sim.K_W3OP], *run.gains) for x in X])
    u3 = np.array([inverse_dynamics(x[0], x[1], x[2], x[4], x[5], x[6], *_v(x, K, w), P)[2] for x, w in zip(X, w3)])
    h = X[:, sim.HS]
    return {
        "t": run.traj.t,
        "q1": X[:, sim.Q1],
        "q2": X[:, sim.Q2],
        "q_t": X[:, sim.QT],
        "q_l": X[:, sim.QL],
        "eta": X[:, sim.QL] - X[:, sim.QT],
        "eta_dot": X[:, sim.DQL] - X[:, sim.DQT],
        "h_s": h,
        "m_p": p.m_p0 * h / p.h_s0,
        "l_p": np.array([p.pendulum_length(v) for v in h]),
        "poured_mass": poured_mass.py_func(h, p.m_p0, p.h_s0),
        "w3": w3,
        "u3": u3,
    }


def _v(x, K, w3):
    from pour_env.control import commanded_accelerations

    return commanded_accelerations(
        x[0], x[1], x[2], x[4], x[5], x[6], K[sim.K_QD1], K[sim.K_QD2], w3, K[sim.K_K1], K[sim.K_K2]
    )


def summary(run: PaperRun) -> dict:
    """The JSON summary of ``pour paper`` (SI units; ``s`` below is :func:`signals`):

    | key | meaning |
    |---|---|
    | h_s_final, m_p_final, poured_mass_final | level [m], liquid mass [kg] and poured mass [kg] at the end |
    | eta_max, eta_dot_min | largest eta [rad], smallest eta_dot [rad/s] (eta_dot_min_after_1s: from t = 1 s) |
    | q_l_abs_max | largest abs(q_l) [rad] |
    | arm_deviation_max | largest deviation of q1, q2 from (pi/2, -pi/2) [rad] |
    | q_t_settling_time | ``baselines.metrics.settling_time`` of q_t in the 2 % band around q_dt [s]; null if q_t is still outside the band at the end |
    | outflow_interruptions | ``pour_env.evaluation.outflow_interruptions`` of the level, as ``pour compare`` counts them: sampled at the control period, or every 1 ms for the continuous PID (7 either way with the paper's gains) |
    | q_dt | the tank's command [rad] |
    | gains | [f1 (P), f2 (D) [s], f3 (I) [1/s]] of the PID (9) |
    | control_period | the PID's sampling period [s], null for the continuous PID |
    | t_end | simulated time [s] |
    | paper_reported | what Section 4 reports (``PAPER_REPORTED``) |
    """
    s = signals(run)
    return {
        "h_s_final": float(s["h_s"][-1]),
        "m_p_final": float(s["m_p"][-1]),
        "poured_mass_final": float(s["poured_mass"][-1]),
        "eta_max": float(s["eta"].max()),
        "eta_dot_min": float(s["eta_dot"].min()),
        "eta_dot_min_after_1s": float(s["eta_dot"][s["t"] >= 1.0].min()) if s["t"][-1] >= 1.0 else None,
        "q_l_abs_max": float(np.abs(s["q_l"]).max()),
        "arm_deviation_max": float(max(np.abs(s["q1"] - math.pi / 2).max(), np.abs(s["q2"] + math.pi / 2).max())),
        "q_t_settling_time": settled if math.isfinite(settled := settling_time(s["t"], s["q_t"], run.q_dt)) else None,
        "outflow_interruptions": outflow_interruptions(s["h_s"]),
        "q_dt": run.q_dt,
        "gains": list(run.gains),
        "control_period": run.control_period,
        "t_end": float(s["t"][-1]),
        "paper_reported": PAPER_REPORTED,
    }


FIGURES = [  # (paper figure, signal, label)
    (3, "q1", "q1 [rad]"),
    (4, "q2", "q2 [rad]"),
    (5, "q_t", "q_t [rad]"),
    (6, "q_l", "q_l [rad]"),
    (7, "eta", "eta [rad]"),
    (8, "eta_dot", "deta/dt [rad/s]"),
    (9, "eta_dot_after_1s", "deta/dt [rad/s]"),
    (10, "h_s", "h_s [m]"),
    (11, "m_p", "m_p [kg]"),
    (12, "l_p", "l_p [m]"),
]
"""Fig. 9 is the paper's claim that deta/dt stays positive: deta/dt from t = 1 s (the whole run if shorter)."""
OVERVIEW = [(key, label) for _, key, label in FIGURES if key != "eta_dot_after_1s"] + [
    ("w3", "w3 [rad]"),
    ("u3", "u3 [N m]"),
    ("poured_mass", "poured mass [kg]"),
]
"""The panels of paper_overview.png: every signal of the figures once, the command w3 and the torque u3."""


def write_figures(run: PaperRun, out: pathlib.Path) -> list[pathlib.Path]:
    """One PNG per paper figure (fig03_q1.png ... fig12_l_p.png) and an overview grid (paper_overview.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pour_env.files import save_figure

    s = signals(run)
    late = s["t"] >= 1.0 if s["t"][-1] >= 1.0 else np.ones(len(s["t"]), dtype=bool)
    s["eta_dot_after_1s"] = s["eta_dot"][late]
    times = {"eta_dot_after_1s": s["t"][late]}
    paths = []
    for num, key, label in FIGURES:
        fig, ax = plt.subplots(figsize=(5, 3.2), layout="constrained")
        ax.plot(times.get(key, s["t"]), s[key], lw=1.2)
        if key.startswith("eta_dot"):
            ax.axhline(0.0, color="k", lw=0.6)
        if key == "q_t":
            ax.axhline(run.q_dt, color="C3", lw=0.8, ls="--", label="q_dt")
            ax.legend()
        title = "deta/dt from t = 1 s" if key == "eta_dot_after_1s" else key
        ax.set(xlabel="t [s]", ylabel=label, title=f"Fig. {num}: {title}")
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(alpha=0.3)
        paths.append(save_figure(fig, out / f"fig{num:02d}_{key}.png", dpi=110))
        plt.close(fig)
    fig, axes = plt.subplots(4, 3, figsize=(12, 10), layout="constrained", sharex=True)
    for ax, (key, label) in zip(axes.flat, OVERVIEW):
        ax.plot(s["t"], s[key], lw=1.0)
        ax.set_title(label)
        ax.ticklabel_format(axis="y", useOffset=False)  # the values themselves, not an offset in a corner
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Section 4 scenario, gains {describe_gains(run.gains)}")
    paths.append(save_figure(fig, out / "paper_overview.png", dpi=90))
    plt.close(fig)
    return paths


def add_command(sub) -> None:
    """``pour paper``."""
    from pour_env.cli import finite, positive

    p = sub.add_parser("paper", help="reproduce the paper's Section 4 (Figures 3-12 and a JSON summary)")
    p.add_argument("--out", default="out/paper", help="folder for the figures (default: out/paper)")
    p.add_argument("--json", help="path of the JSON summary (default: OUT/paper.json)")
    p.add_argument(
        "--t-end", type=positive("--t-end"), default=30.0, help="simulated time [s] (default 30, at most 3600)"
    )
    p.add_argument(
        "--gains",
        type=finite("--gains"),
        nargs=3,
        metavar=("F1", "F2", "F3"),
        default=PAPER_GAINS,
        help=f"PID gains of eq. (9): {', '.join(GAIN_LABELS)} (default: the paper's "
        + " ".join(map(str, PAPER_GAINS))
        + ")",
    )
    p.add_argument(
        "--control-period",
        type=positive("--control-period"),
        default=None,
        help="sample the PID every this many seconds (1 ms to 0.1 s), as Pour-v0 does (default: continuous PID)",
    )
    p.add_argument("--gif", metavar="PATH", help="also write an animated GIF of the first 6 s (render extra)")
    p.set_defaults(func=main)


def main(args) -> int:
    import time

    from pour_env.cli import UserError, check_outputs, require_modules
    from pour_env.files import write_json

    if args.t_end > 3600:
        raise UserError(f"--t-end {args.t_end}: at most 3600 s")
    if args.control_period is not None and not 1e-3 <= args.control_period <= 0.1:
        raise UserError(f"--control-period {args.control_period}: must be in [0.001, 0.1] s")
    out = pathlib.Path(args.out)
    json_path = pathlib.Path(args.json) if args.json else out / "paper.json"
    check_outputs(folders=[("--out", out)], files=[("--json", json_path), ("--gif", args.gif)])
    if args.gif:
        require_modules("--gif", "render", "pygame", "PIL")  # before the run, not after
    t0 = time.perf_counter()
    result = run(gains=args.gains, t_end=args.t_end, control_period=args.control_period)
    bad = ~np.all(np.isfinite(result.traj.X), axis=1)
    if bad.any():
        raise UserError(
            f"the closed loop with gains {describe_gains(args.gains)} diverged (non-finite state at "
            f"t = {result.traj.t[np.argmax(bad)]:.3g} s); nothing written"
        )
    wall = time.perf_counter() - t0
    s = summary(result)
    s["wall_time_s"] = wall
    paths = write_figures(result, out)
    write_json(json_path, s)
    if args.gif:
        from pour_env.render import write_gif
        from pour_env.scenarios import PAPER_TARGET_MASS

        write_gif(result.params, result.traj.t, result.traj.X, PAPER_TARGET_MASS, args.gif, seconds=6.0)
    for k in (
        "h_s_final",
        "m_p_final",
        "eta_dot_min",
        "q_l_abs_max",
        "arm_deviation_max",
        "q_t_settling_time",
        "outflow_interruptions",
    ):
        print(f"{k:22s} {s[k]}")
    rep = s["paper_reported"]
    print(f"paper reports h_s_final {rep['h_s_final']} m, m_p_final {rep['m_p_final']} kg")
    print(f"simulated {s['t_end']:.1f} s in {wall:.3f} s; wrote {len(paths)} figures to {out}, summary to {json_path}")
    return 0
