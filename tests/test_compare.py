"""pour compare end to end: files, columns, JSON keys, and that a controller's config reaches its row."""

import csv
import json

import numpy as np
import pytest

from baselines.policy import IDPIDPolicy
from benchmarks import compare
from pour_env import scenarios
from pour_env.cli import main
from pour_env.control import PAPER_GAINS
from pour_env.evaluation import Controller


@pytest.mark.slow  # every default controller, MPC's included: ~40 s
def test_compare_quick_end_to_end(tmp_path):
    assert main(["compare", "--quick", "--out", str(tmp_path)]) == 0
    for name in ("compare.md", "compare.csv", "compare.json", "compare_metrics.png", "compare_paper_trajectories.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    data = json.loads((tmp_path / "compare.json").read_text())
    assert set(data["controllers"]) == set(compare.DEFAULT)
    for row in data["controllers"].values():
        for key in ("success", "success_final", "mass_error_kg", "q_l_abs_max", "overpour_kg"):
            m = row["overall"][key]
            assert m["ci_low"] <= m["mean"] <= m["ci_high"] and m["n"] == 5, key  # 1 paper + 4 default episodes
        assert isinstance(row["privileged"], list)
    assert data["controllers"]["ppo_w3"]["privileged"] == ["liquid state"]
    assert data["controllers"]["paper_pid"]["privileged"] == []
    # every other controller paired with the paper on the same episodes: success at the end is defined in each,
    # so its paired mean is the difference of the two means
    paper = data["controllers"]["paper_pid"]
    assert "against_paper" not in paper
    for name, row in data["controllers"].items():
        if name != "paper_pid":
            d = row["against_paper"]["success_final"]
            assert d["n"] == 5 and d["mean"] == pytest.approx(
                row["overall"]["success_final"]["mean"] - paper["overall"]["success_final"]["mean"]
            )
            assert not row["against_paper"]["pouring_time_s"]["better"]  # at most 5 pairs: no evidence
    assert "Against the paper's ID+PID, paired" in (tmp_path / "compare.md").read_text()
    with open(tmp_path / "compare.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(compare.DEFAULT) * 2
    assert {"controller", "scenario", "episodes", "success_mean", "pouring_time_s_ci_high", "success_n"} <= set(rows[0])


@pytest.mark.slow
def test_changing_a_controllers_gains_changes_its_row():
    ctrls = [
        Controller("a", lambda: IDPIDPolicy(gains=PAPER_GAINS)),
        Controller("b", lambda: IDPIDPolicy(gains=(2.0, 0.5, 2.9))),
    ]
    res = compare.run(ctrls, [scenarios.SUITE["paper"]], seeds=1, progress=False)
    a, b = res["controllers"]["a"]["overall"], res["controllers"]["b"]["overall"]
    assert a["mass_error_kg"]["mean"] != b["mass_error_kg"]["mean"]
    assert a["q_l_abs_max"]["mean"] != b["q_l_abs_max"]["mean"]


def test_against_the_paper_pairs_each_episode_with_the_papers_own():
    """The paper's PID under another name pairs with the paper episode for episode: every difference 0, its interval
    [0, 0] (a shifted pairing would put one scenario's slosh against another's); the whole pour is not paired (the
    paper's PID never returns)."""
    twin = Controller("twin", lambda: IDPIDPolicy(gains=PAPER_GAINS))
    res = compare.run([compare.REGISTRY["paper_pid"](), twin], [scenarios.SUITE["default"]], seeds=8, progress=False)
    assert "against_paper" not in res["controllers"]["paper_pid"]
    for k, d in res["controllers"]["twin"]["against_paper"].items():
        assert d["mean"] == d["ci_low"] == d["ci_high"] == 0.0 and not d["better"], k
    assert res["controllers"]["twin"]["against_paper"]["q_l_abs_max"]["n"] == 8
    cycle = compare.run(
        [compare.REGISTRY["paper_pid"](), compare.REGISTRY["cycle_pid"]()],
        [scenarios.CYCLE_SUITE["cycle"]],
        seeds=1,
        progress=False,
    )
    assert all("against_paper" not in r for r in cycle["controllers"].values())


def test_unknown_controller_is_a_user_error(capsys):
    assert main(["compare", "--quick", "--controllers", "nonesuch"]) == 2
    assert "unknown controller 'nonesuch'" in capsys.readouterr().err


def test_the_sensor_noise_family_is_the_env_option():
    """The comparison's noise is the env's sensor_noise (one definition): its episodes differ from the clean
    family's on the same seeds for the paper's PID, which reads the noisy sensors."""
    from pour_env import evaluation

    noisy, clean = scenarios.SUITE["sensor_noise"].env_kwargs, scenarios.SUITE["default"].env_kwargs
    assert noisy == {**clean, "sensor_noise": scenarios.NOISE_0005}
    seeds = evaluation.eval_seeds(4)
    a = evaluation.run_episodes(IDPIDPolicy(), seeds, noisy).metrics
    b = evaluation.run_episodes(IDPIDPolicy(), seeds, clean).metrics
    assert not np.array_equal(a["control_effort"], b["control_effort"])


def test_outflow_interruptions_counts_restarts_after_any_stop():
    from pour_env.evaluation import outflow_interruptions

    h = np.array([0.14, 0.14, 0.13, 0.12, 0.12, 0.11, 0.11, 0.11, 0.10, 0.10])  # start, stop, restart, stop, restart
    assert outflow_interruptions(h) == 2  # the first start is not a restart
    assert outflow_interruptions(h[:5]) == 0  # a stop that never restarts is the end of pouring
    assert outflow_interruptions(np.full(6, 0.14)) == 0
    np.testing.assert_array_equal(outflow_interruptions(np.stack([h, h[::-1]], axis=1)), [2, 0])


@pytest.mark.slow
def test_outflow_interruptions_mean_the_same_in_pour_compare_and_pour_paper(tmp_path):
    """On the paper's scenario, the paper's ID+PID sampled every 10 ms (as Pour-v0 runs it): pour compare's
    JSON and pour paper's JSON count the same restarts of outflow, and run_episodes' count is the shared one
    applied to the poured mass it records."""
    from pour_env import evaluation

    assert main(["compare", "--controllers", "paper_pid", "--scenarios", "paper", "--out", str(tmp_path / "c")]) == 0
    cmp = json.loads((tmp_path / "c" / "compare.json").read_text())
    from_compare = cmp["controllers"]["paper_pid"]["by_scenario"]["paper"]["outflow_interruptions"]["mean"]
    args = ["paper", "--control-period", "0.01", "--t-end", "15", "--out", str(tmp_path / "p")]
    assert main(args) == 0
    from_paper = json.loads((tmp_path / "p" / "paper.json").read_text())["outflow_interruptions"]
    assert from_compare == from_paper == 7
    batch = evaluation.run_episodes(
        IDPIDPolicy(), [evaluation.EVAL_SEED0], scenarios.SUITE["paper"].env_kwargs, record=True
    )
    assert batch.metrics["outflow_interruptions"][0] == evaluation.outflow_interruptions(-batch.traj["poured_mass"])[0]


def test_a_run_folder_is_a_controller(run_dir):
    """pour compare --controllers RUN_DIR: a run compared before it is shipped, named by its folder."""
    from benchmarks.compare import resolve

    (ctrl,) = resolve([str(run_dir)])
    assert ctrl.name == run_dir.name and ctrl.env_kwargs["frame_skip"] == 5


def test_every_registered_controller_resolves_and_the_opt_in_ones_stay_out_of_the_default():
    assert set(compare.DEFAULT) < set(compare.REGISTRY)
    cycle_only = set(compare.CYCLE_DEFAULT) - set(compare.DEFAULT)  # the whole pour's (pour compare --task cycle)
    assert cycle_only == {"cycle_pid", "cycle_pid_paper_gains", "ppo_cycle"} and set(compare.CYCLE_DEFAULT) < set(
        compare.REGISTRY
    )
    assert {"shaped_pid_zv", "lqg_50ms", "lqg_full_50ms", "lqg_weighing_20ms", "lqg_start_tilt", "nmpc"} == set(
        compare.REGISTRY
    ) - set(compare.DEFAULT) - cycle_only
    for c in compare.resolve(sorted(compare.REGISTRY)):
        assert c.name in compare.REGISTRY and c.make_policy() is not None
