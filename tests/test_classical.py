"""The classical competitors (baselines.shaping, .lqg, .mpc) against physics and their own claims."""

import math

import numpy as np
import pytest

pytest.importorskip("casadi")
pytest.importorskip("control")

from baselines import lqg, mpc, shaping  # noqa: E402
from baselines.policy import IDPIDPolicy  # noqa: E402
from baselines.schedule import JOINTS, LevelSchedule, slosh_mode  # noqa: E402
from pour_env import evaluation, sim, symbolic  # noqa: E402
from pour_env.config import PourConfig  # noqa: E402
from pour_env.control import W3_RANGE  # noqa: E402
from pour_env.params import PAPER  # noqa: E402
from pour_env.vector import PourVectorEnv  # noqa: E402


@pytest.mark.parametrize("kind", shaping.SHAPERS)
@pytest.mark.parametrize("ramp_time", [0.0, 0.5])
def test_shaper_ends_exactly_at_the_reference_and_fires_on_the_phase(kind, ramp_time):
    omega, zeta, dt = 15.0, 0.08, 0.001
    sh = shaping.TimeVaryingShaper(kind, np.array([-0.4]), np.array([-0.6]), ramp_time)
    r = np.array([sh.step(dt, np.array([omega]), np.array([zeta]))[0] for _ in range(2000)])
    assert r[-1] == -0.6
    half_period = math.pi / (omega * math.sqrt(1 - zeta**2))
    n_imp = len(shaping.impulses(kind, zeta)[0])
    np.testing.assert_allclose(sh.fire_time[0], half_period * np.arange(n_imp), atol=dt)
    assert np.all(np.diff(r) <= 1e-15)  # monotone towards the target: no overshoot in the reference


def _hold_step(w3_of_t, q0: float, t_end: float, dt: float = 0.01):
    """The paper's plant under law (8) with w3(t) held per period, from rest at q_t = q0 with the liquid at rest."""
    x = sim.initial_state(PAPER, q=(math.pi / 2, -math.pi / 2, q0, 0.0), dq=(0.0, 0.0, 0.0, 0.0))
    X = x[None].copy()
    K, P = sim.controller_row(PAPER, q0)[None], PAPER.as_array()[None]
    out = []
    for k in range(int(round(t_end / dt))):
        sim.advance_one(X, 0, w3_of_t(k * dt), sim.HOLD, K, P, P, dt, 1)
        out.append(X[0].copy())
    return np.array(out)


@pytest.mark.parametrize("kind", shaping.SHAPERS)
def test_shaped_step_leaves_ten_times_less_slosh_on_a_fixed_level_tank(kind):
    """A 0.1 rad tank move well below the onset angle (no outflow): residual |q_l| 1-3 s after the shaper's last
    impulse, shaped vs the plain step, the shaper tuned to the linearised closed loop's slosh mode."""
    q0, q1 = -0.15, -0.25
    A, B, _ = symbolic.linearize(q1, PAPER.h_s0, PAPER)
    omega, zeta = shaping.closed_loop_mode(A, B, (0.0, 0.0, 0.0))
    sh = shaping.TimeVaryingShaper(kind, np.array([q0]), np.array([q1]))
    shaped = _hold_step(lambda t: sh.step(0.01, np.array([omega]), np.array([zeta]))[0], q0, 5.0)
    step = _hold_step(lambda t: q1, q0, 5.0)
    assert np.all(shaped[:, sim.HS] == PAPER.h_s0) and np.all(step[:, sim.HS] == PAPER.h_s0)  # the level is fixed
    assert shaped[-1, sim.QT] == pytest.approx(step[-1, sim.QT], abs=1e-6)  # the same final tank angle
    last = sh.fire_time[0].max()
    window = slice(int((last + 1.0) / 0.01), int((last + 3.0) / 0.01))
    residual_shaped = np.abs(shaped[window, sim.QL]).max()
    residual_step = np.abs(step[window, sim.QL]).max()
    assert residual_step > 1e-4  # the plain step does slosh
    assert residual_shaped * 10 <= residual_step


def test_shaped_pid_keeps_the_rate_of_a_tank_that_starts_turning():
    """The paper's scenario starts with the tank turning (dq_t0 = -pi/12 rad/s): over the first 10 ms the shaped
    PID's reference (its lead, shaping.LEAD_TIME) leaves the tank's rate nearly as it was, where a reference at the
    tank's angle would brake it by K1 dq_t0 dt; and the reference still ends at q_dt."""
    from pour_env.control import K1
    from pour_env.observations import decode_observation

    venv = PourVectorEnv(1)
    obs, _ = venv.reset(seed=0)
    pol = shaping.ShapedPID()
    pol.begin(venv)
    dq0 = decode_observation(obs.astype(np.float64), "measured")["dq_t"][0]
    assert dq0 == pytest.approx(-math.pi / 12)
    action, _ = pol.predict(obs, episode_start=np.ones(1, bool))
    obs, *_ = venv.step(action)
    dq1 = decode_observation(obs.astype(np.float64), "measured")["dq_t"][0]
    braking = K1 * abs(dq0) * venv.config.step_time  # 0.029 rad/s
    assert abs(dq1 - dq0) < 0.1 * braking
    for _ in range(500):
        r = pol.reference.step(np.full(1, 0.3))[0]
    assert r[0] == pytest.approx(venv.scenarios[0].q_dt, abs=1e-6)  # q_dt as observed (float32); the lead gone


def test_slosh_mode_of_the_linearisation_is_near_eq_2_and_the_shaper_modes_differ_as_documented():
    h = PAPER.h_s0 * (1 - 0.3655 / PAPER.m_p0)
    A, B, _ = symbolic.linearize(-PAPER.critical_angle(h), h, PAPER)
    omega, zeta = slosh_mode(A)
    eq2 = 2 * math.pi * PAPER.slosh_frequency(h)
    assert abs(omega / eq2 - 1) < 0.1
    assert zeta > PAPER.c / (2 * PAPER.liquid_mass(h) * eq2)  # the tank's motion adds damping


def _point(period=0.01):
    sched = LevelSchedule(PAPER, sim.controller_row(PAPER, -PAPER.eta_c0), period, PAPER.h_s0 - 0.01)
    return sched.points[0]


def test_kalman_estimate_of_the_slosh_from_the_joints_converges_on_the_linear_plant():
    """The linear plant with 0.01 rad of slosh; the filter (the 8 states and the disturbance on w3) starts at
    q_l = 0 and sees only the joints."""
    p, T = _point(), 0.01
    _, M = lqg.design(p, T, JOINTS, lqg.sensor_std(PourConfig(), 6))
    omega, _ = slosh_mode(p.A)
    x = np.append(p.x_eq, 0.0)
    x[3] = 0.01
    xh = np.append(p.x_eq, 0.0)

    def amplitude(e):  # of the slosh error: angle and rate on one scale
        return math.hypot(e[3], e[7] / omega)

    initial = amplitude(x - xh)
    errors = []
    for k in range(150):
        xh = xh + M @ (x[list(JOINTS)] - xh[list(JOINTS)])
        errors.append(amplitude(x - xh))
        x, xh = p.step(x, p.q_eq), p.step(xh, p.q_eq)
    assert max(errors[100:]) < 0.1 * initial  # below 10 % after 1 s
    assert errors[5] > 0.1 * initial  # and not instantly: the joints see the slosh only through its reaction


def test_kalman_estimate_on_the_nonlinear_plant_the_paper_scenario(capsys):
    """Reported: the RMS error of the joints-only estimate of q_l over the paper scenario (the nonlinear plant, with
    outflow), against the RMS of q_l itself."""
    venv = PourVectorEnv(1)
    obs, _ = venv.reset(seed=0)
    pol = lqg.LQGPolicy()
    pol.begin(venv)
    start = np.ones(1, bool)
    est, true = [], []
    for _ in range(venv.max_episode_steps):
        action, _ = pol.predict(obs, episode_start=start)
        start[:] = False
        est.append(pol._x[0, 3])  # the estimate the action was computed from, advanced to this step
        obs, _, term, trunc, _ = venv.step(action)
        true.append(venv.core.X[0, sim.QL])
        if term[0] or trunc[0]:
            break
    est, true = np.array(est), np.array(true)
    rms_error, rms = np.sqrt(np.mean((est - true) ** 2)), np.sqrt(np.mean(true**2))
    with capsys.disabled():
        print(
            f"\njoints-only Kalman estimate of q_l, paper scenario: RMS error {rms_error:.2e} rad, RMS q_l {rms:.2e} rad"
        )
    assert rms_error < rms  # better than knowing nothing of the slosh (an estimate of zero)


@pytest.mark.slow  # a 15 s closed loop of the CasADi MPC: ~3 s each
@pytest.mark.parametrize("observation", ["full", "measured"])
def test_mpc_respects_its_constraints_on_the_nominal_scenario(observation):
    pol = mpc.LinearMPC(observation)
    b = evaluation.run_episodes(pol, [0], {"observation": observation, "frame_skip": 5}, record=True)
    w3, q_l, poured = b.traj["w3"][:, 0], b.traj["q_l"][:, 0], b.traj["poured_mass"][:, 0]
    target = b.traj["target_mass"][0]
    assert np.all((W3_RANGE[0] <= w3) & (w3 <= W3_RANGE[1]))
    assert np.nanmax(np.abs(q_l)) <= mpc.Q_L_MAX
    # eta kept below the target's tilt at the decisions: at most the task's tolerance poured past the target
    assert poured.max() <= target + PourConfig().mass_tolerance
    assert pol.solve_times and np.mean(pol.solve_times) < 0.05  # solved within one 50 ms decision


@pytest.fixture(scope="module")
def default_scenarios():
    """Per-episode metrics of the paper's PID and the joints-only classical controllers on 32 evaluation scenarios of
    the default randomisation, and the name of the classical controller with the highest success."""
    seeds = evaluation.eval_seeds(32)
    runs = {
        "paper_pid": (IDPIDPolicy(), {}),
        "shaped_pid": (shaping.ShapedPID(), {}),
        "lqg": (lqg.LQGPolicy(), {}),
        "mpc": (mpc.LinearMPC(), {"frame_skip": 5}),
    }
    m = {k: evaluation.run_episodes(p, seeds, {"randomize": "default", **kw}).metrics for k, (p, kw) in runs.items()}
    return m, max(("shaped_pid", "lqg", "mpc"), key=lambda k: m[k]["success"].mean())


@pytest.mark.slow
def test_best_classical_controller_on_the_joints_succeeds_more_than_the_paper_pid_in_a_third_of_its_time(
    default_scenarios,
):
    m, best = default_scenarios
    paper = m["paper_pid"]
    assert m[best]["success"].mean() >= paper["success"].mean()
    assert np.nanmean(m[best]["pouring_time_s"]) <= np.nanmean(paper["pouring_time_s"]) / 3


@pytest.mark.slow
def test_best_classical_controller_on_the_joints_sloshes_no_more_than_the_paper_pid(default_scenarios):
    m, best = default_scenarios
    assert m[best]["q_l_abs_max"].mean() <= m["paper_pid"]["q_l_abs_max"].mean()


@pytest.mark.slow
def test_lqg_with_the_liquid_measured_beats_the_paper_pid_on_all_four_measures_and_damps_the_first_peak():
    """Paired on 64 evaluation scenarios (the paper's PID pours in about a quarter of them, and pouring time needs pairs
    on 10 or more): the liquid weighed as the tank (LIQUID_MEASURED_WEIGHTS) beats the paper's PID on success, pouring
    time, max |q_l| and over-pour, and takes a tenth or more off the first peak of WEIGHTS' LQG."""
    seeds, full = evaluation.eval_seeds(64), {"randomize": "default", "observation": "full"}
    m = {
        "paper_pid": evaluation.run_episodes(IDPIDPolicy(), seeds, {"randomize": "default"}).metrics,
        "lqg_full": evaluation.run_episodes(lqg.LQGPolicy("full"), seeds, full).metrics,
        "lqg_full_loose": evaluation.run_episodes(lqg.LQGPolicy("full", weights=lqg.WEIGHTS), seeds, full).metrics,
    }
    d = evaluation.paired_differences([m["lqg_full"]], m["paper_pid"])
    assert all(v["better"] for v in d.values()), d
    tight = evaluation.paired_differences([m["lqg_full"]], m["lqg_full_loose"])["q_l_abs_max"]
    assert tight["better"] and tight["mean"] <= -0.1 * m["lqg_full_loose"]["q_l_abs_max"].mean()
    assert m["lqg_full"]["success_final"].mean() >= m["lqg_full_loose"]["success_final"].mean()


def test_lqg_weighs_the_liquid_as_the_tank_only_where_clean_sensors_measure_it():
    def weights(observation, **kw):
        return lqg.default_weights(PourConfig(observation=observation, **kw), observation)

    assert weights("full") is lqg.LIQUID_MEASURED_WEIGHTS
    assert lqg.LIQUID_MEASURED_WEIGHTS["q_l"] == lqg.WEIGHTS["q_t"] < lqg.WEIGHTS["q_l"]
    assert weights("full", sensor_noise={"joint_angle": 0.005}) is lqg.LIQUID_MEASURED_WEIGHTS  # the liquid's clean
    for kw in ({"sensor_noise": "robot"}, {"sensor_noise": {"liquid_rate": 0.01}}):
        assert weights("full", **kw) is lqg.WEIGHTS
    assert weights("measured") is lqg.WEIGHTS and weights("load_cell") is lqg.WEIGHTS
    venv = PourVectorEnv(2, config=PourConfig(observation="full", randomize="default"))
    venv.reset(seed=[0, 1])
    obs = venv.core.obs.copy()
    for given, used in ((None, lqg.LIQUID_MEASURED_WEIGHTS), (lqg.WEIGHTS, lqg.WEIGHTS)):
        pol = lqg.LQGPolicy("full", weights=given)
        pol.begin(venv)
        pol.start(obs)
        pol.update(pol.measure(obs))
        pol.restart([1], venv.scenarios[1:], obs[1:])
        for sched, designs in pol.schedules:  # begin's designs and restart's
            K, _ = lqg.design(sched.points[0], pol.period, pol.measured, pol._sensor_std, used)
            np.testing.assert_array_equal(designs[0][0], K)
    venv.close()


@pytest.mark.slow
def test_nonlinear_mpc_respects_its_constraints_over_the_first_seconds_of_the_paper_scenario():
    pol = mpc.NonlinearMPC()
    b = evaluation.run_episodes(pol, [0], {"observation": "full", "frame_skip": 5, "episode_time": 2.0}, record=True)
    w3, q_l, poured = b.traj["w3"][:, 0], b.traj["q_l"][:, 0], b.traj["poured_mass"][:, 0]
    assert np.all((W3_RANGE[0] <= w3) & (w3 <= W3_RANGE[1]))
    assert np.nanmax(np.abs(q_l)) <= mpc.Q_L_MAX + 0.002  # soft, on a model whose outflow is smoothed
    assert poured.max() <= b.traj["target_mass"][0] + PourConfig().mass_tolerance
    assert poured[-1] > 0.5 * b.traj["target_mass"][0]  # and it pours


@pytest.mark.parametrize("make", [shaping.ShapedPID, lqg.LQGPolicy, mpc.LinearMPC])
def test_model_based_policies_say_what_they_need(make):
    obs = np.zeros((2, 10), dtype=np.float32)
    with pytest.raises(RuntimeError, match=r"begin\(venv\) must see the scenarios"):
        make().predict(obs, episode_start=np.ones(2, bool))
    venv = PourVectorEnv(2, frame_skip=5 if make is mpc.LinearMPC else 1)
    obs, _ = venv.reset(seed=[1, 2])
    pol = make()
    pol.begin(venv)
    with pytest.raises(RuntimeError, match="must pass episode_start"):
        pol.predict(obs)
    pol.predict(obs, episode_start=np.ones(2, bool))
    with pytest.raises(ValueError, match="restarts all its envs together"):
        pol.predict(obs, episode_start=np.array([True, False]))
    action, _ = pol.predict(obs, episode_start=np.zeros(2, bool))
    assert action.shape == (2, 1) and np.all(np.abs(action) <= 1)
