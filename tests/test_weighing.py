"""The weighing LQG (baselines.weighing): its static model is the plant's at rest, it finds the tank's width from the
load cell and pours the target from tanks the nominal model misjudges, and it refuses bad settings in one line."""

import numpy as np
import pytest

pytest.importorskip("control")

from baselines import weighing  # noqa: E402
from baselines.lqg import LQGPolicy  # noqa: E402
from pour_env import evaluation, scenarios  # noqa: E402
from pour_env.config import PourConfig  # noqa: E402
from pour_env.control import tank_angle_for_mass  # noqa: E402
from pour_env.vector import PourVectorEnv  # noqa: E402


@pytest.mark.parametrize("scale", [0.9, 0.97, 1.04, 1.1])
@pytest.mark.parametrize("h_s0", [0.12, 0.15])
def test_the_static_model_is_the_plant_at_rest_and_its_width_is_found_again(scale, h_s0):
    """static_pour is what the scenario's plant (scenarios.build with R_scale) pours with its surface at the rim, and
    width_for_pour inverts it; a wider tank pours more at the same tilt."""
    s = scenarios.build({"R_scale": scale, "h_s0": h_s0, "target_mass": 0.3})
    eta = -tank_angle_for_mass(0.3, s.plant)
    plant_pours = s.plant.poured_mass(s.plant.rim_level(eta))
    assert weighing.static_pour(eta, s.nominal, scale) == pytest.approx(plant_pours, abs=1e-12)
    assert plant_pours == pytest.approx(0.3, abs=1e-9)
    assert weighing.width_for_pour(eta, plant_pours, s.nominal, 0.8, 1.2) == pytest.approx(scale, abs=1e-7)
    assert weighing.static_pour(eta, s.nominal, scale * 1.01) > plant_pours
    assert weighing.width_for_pour(eta, 10.0, s.nominal, 0.8, 1.2) == 1.2  # nothing in the range pours that much


CASES = [{"R_scale": r, "h_s0": h, "target_mass": m} for r in (0.9, 1.1) for h in (0.12, 0.15) for m in (0.15, 0.6)]
"""The corners of the hard level's width, level and target ranges, otherwise the paper's plant."""


@pytest.fixture(scope="module")
def corners():
    seeds = list(range(len(CASES)))
    env = {"randomize": "hard", "observation": "load_cell"}
    pol = weighing.WeighingLQG()
    weighed = evaluation.run_episodes(pol, seeds, env, options=CASES, record=True)
    alone = evaluation.run_episodes(LQGPolicy("load_cell"), seeds, env, options=CASES).metrics
    return pol, weighed, alone


def test_weighing_pours_the_target_where_the_nominal_model_misjudges_the_width(corners):
    """At the corners the LQG alone misses every target; the weighing LQG pours all but one within the band. The
    one (seed 4: the smallest target from the widest tank at the lowest level) is poured 1.06 times over by the start's
    slosh and initial rate within 0.5 s, before anything is weighed (module docstring of baselines.weighing)."""
    pol, weighed, alone = corners
    tol = PourConfig().mass_tolerance
    assert np.all(alone["mass_error_kg"] > tol)
    assert weighed.metrics["success_final"].sum() >= len(CASES) - 1
    target = weighed.traj["target_mass"]
    overshot = weighed.traj["poured_mass"].max(axis=0) > target + tol
    assert np.all(weighed.traj["poured_mass"][50:][:, overshot] == weighed.traj["poured_mass"][50, overshot])


def test_weighing_finds_the_tank_width_from_the_load_cell(corners):
    pol, _, _ = corners
    true = np.array([c["R_scale"] for c in CASES])
    found = np.isfinite(pol.width_estimate)
    assert found.sum() >= len(CASES) - 2  # a tank whose first move already pours the target needs no estimate
    assert np.all(np.abs(pol.width_estimate[found] - true[found]) <= 0.01 * true[found])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"first_share": 0.0}, "first_share"),
        ({"width_tolerance": 0.7}, "width_tolerance"),
        ({"hold_time": 0.5, "weigh_time": 0.6}, "weigh_time"),
        ({"back_off": float("nan")}, "back_off"),
        ({"top_up_gap": -0.001}, "top_up_gap"),
    ],
)
def test_bad_settings_are_one_line_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field} = .*: must be in [\[(]") as e:
        weighing.WeighingLQG(**kwargs)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("scale", [0.9, 1.0, 1.07])
def test_the_start_tilt_shows_the_width(scale):
    """The outpouring starts with the surface at the rim, so the start tilt at the initial level is the plant's eq. (4)
    angle, and width_at_rim reads the plant's width back from it."""
    s = scenarios.build({"R_scale": scale, "h_s0": 0.13})
    assert weighing.width_at_rim(-s.x0[2], s.nominal) == pytest.approx(scale, abs=1e-9)


def test_a_weighing_that_reads_almost_nothing_only_bounds_the_width():
    """Step 3: a held tilt that poured less than MIN_SHARE of the target leaves the width unestimated, lowers the widest
    width still possible to the one whose static model pours MIN_SHARE there, and moves further, to the angle that pours
    FIRST_SHARE from that tank."""
    venv = PourVectorEnv(1, observation="load_cell", randomize="hard")
    obs, _ = venv.reset(seed=[3])
    pol = weighing.WeighingLQG()
    pol.begin(venv)
    action, _ = pol.predict(obs, episode_start=np.ones(1, bool))
    while not np.isfinite(pol.reference.end_time()[0]):  # until the first move's last impulse has fired
        obs, *_ = venv.step(action)
        action, _ = pol.predict(obs, episode_start=np.zeros(1, bool))
    s, held = pol.scenarios[0], pol._held(0)
    pol._t[0] = pol.reference.end_time()[0] + pol.hold_time  # the hold is over, one sample weighed: nothing poured
    pol._weighed[0] = pol._reading[0] = [0.0, -held, 1.0]
    pol._weigh(np.zeros(1))
    widest = pol._widest[0]
    assert np.isnan(pol.width_estimate[0]) and widest < 1.0 + weighing.WIDTH_TOLERANCE
    assert weighing.static_pour(-held, s.nominal, widest) == pytest.approx(weighing.MIN_SHARE * s.target_mass, rel=1e-6)
    angle = pol._first[0] + pol._moves.r1[0]
    assert angle < held  # further
    expected = tank_angle_for_mass(weighing.FIRST_SHARE * s.target_mass, s.nominal.widened(widest))  # eq. (4), (5)
    assert angle == pytest.approx(expected, abs=1e-12)


def test_weighing_needs_a_window_of_samples():
    """A weigh window shorter than a control period would never weigh. (Its start, restart and act path, a residual
    agent's, is its predict path: tests/test_residual.py.)"""
    venv = PourVectorEnv(2, observation="load_cell")
    venv.reset(seed=[1, 2])
    with pytest.raises(ValueError, match=r"^weigh_time = 0.005: must be at least the control period"):
        weighing.WeighingLQG(hold_time=0.5, weigh_time=0.005).begin(venv)
