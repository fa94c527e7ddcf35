"""``pour export-zoo RUN_DIR``: a ``pour train`` run folder (a shipped agent's too) in rl-zoo3's layout, for
``python -m rl_zoo3.enjoy``.

zoo reads ``FOLDER/<zoo algo>/<ENV>_<N>/<ENV>.zip`` with ``<ENV>/config.yml``, ``<ENV>/args.yml`` (its
env_kwargs) and ``<ENV>/vecnormalize.pkl``; the export writes them from the run (its model as is, its
statistics as the VecNormalize pickle zoo loads, its env arguments: how it acts and observes, and its
training distribution). The pickle is written here from the run's npz arrays, after the run loaded safely
(agents/runs.py); zoo's enjoy unpickles it and the model, as it does every zoo run.
"""

from __future__ import annotations

import pathlib
import shutil

from pour_env.cli import UserError


def export_run(run: str | pathlib.Path, folder: str | pathlib.Path) -> pathlib.Path:
    """``run`` written in rl-zoo3's layout under ``folder`` as the next experiment of its algorithm and env id
    (zoo's numbering); returns the experiment folder."""
    import yaml

    from agents.algos import ALGOS
    from agents.runs import RUN_KWARGS, NormalizedPolicy, normalized, read_yaml
    from pour_env import ENV_ID, VARIANTS
    from pour_env.sb3 import PourSB3VecEnv

    run = pathlib.Path(run)
    config = read_yaml(run / "config.yml") if (run / "config.yml").is_file() else {}
    if config.get("residual"):
        raise UserError(f"{run}: a residual agent (residual: {config['residual']}) acts through the "
                        "controller it corrects beside it, which rl-zoo3 does not run; pour evaluate and "
                        "pour compare do")  # fmt: skip
    policy = NormalizedPolicy(run)  # refuses what a run folder must not hold
    saved = read_yaml(run / "args.yml", "a mapping of arguments") if (run / "args.yml").exists() else {}
    env_id = saved.get("env") if saved.get("env") in VARIANTS else ENV_ID
    keep = (*RUN_KWARGS, "action_mode", "randomize", "task", "episode_time")
    env_kwargs = {k: v for k, v in {**policy.env_kwargs, "action_mode": policy.mode}.items() if k in keep}
    base = pathlib.Path(folder) / ALGOS[policy.algo].zoo
    n = 1
    while (base / f"{env_id}_{n}").exists():
        n += 1
    exp = base / f"{env_id}_{n}"
    (exp / env_id).mkdir(parents=True)
    shutil.copyfile(run / "model.zip", exp / f"{env_id}.zip")
    config = {**{k: v for k, v in config.items() if k != "env_kwargs"}, "env_kwargs": env_kwargs}
    config["normalize"] = policy.stats is not None
    (exp / env_id / "config.yml").write_text(yaml.safe_dump(config))
    (exp / env_id / "args.yml").write_text(yaml.safe_dump({"env_kwargs": env_kwargs}))
    if policy.stats is not None:
        venv = PourSB3VecEnv(1, **env_kwargs)
        normalized(venv, policy.stats, training=False).save(str(exp / env_id / "vecnormalize.pkl"))
        venv.close()
    return exp


def add_command(sub) -> None:
    p = sub.add_parser("export-zoo", help="write a run folder in rl-zoo3's layout, for python -m rl_zoo3.enjoy")
    p.add_argument("run", metavar="RUN_DIR", help="a pour train run folder (e.g. agents/pretrained/ppo_w3)")
    p.add_argument("--folder", default="logs", help="zoo's log folder (-f of rl_zoo3.enjoy; default logs)")
    p.set_defaults(func=main)


def main(args) -> int:
    exp = export_run(args.run, args.folder)
    algo, (env_id, n) = exp.parent.name, exp.name.rsplit("_", 1)
    print(f"{exp}: python -m rl_zoo3.enjoy --algo {algo} --env {env_id} --gym-packages pour_env -f {args.folder} "
          f"--exp-id {n}")  # fmt: skip
    return 0
