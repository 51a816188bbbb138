"""The agent study: agents that choose ``t_o`` trained per (controller, reward) on random scenarios,
then scored by ``evaluate.py policies --policy`` on 200 held-out scenarios.

    python studies/agent_study.py                                    # damped x {flight_time, settling_time}
    python studies/agent_study.py --controller damped --reward iae   # one setting
    python studies/agent_study.py --controller nmpc paper_literal --reward flight_time
    python studies/agent_study.py --controller nmpc --sampler wide --reward settling_time --oracle-step 0.5

For each setting, five agents, each with the package's default hyperparameters
(``impc_gym/hyperparams/``) and training seed 1, in ``runs/study/<controller>-<reward>/<agent>``:

* ``linucb``: disjoint LinUCB on the scenario's features, 2000 flights;
* ``linear_gaussian``: a linear-Gaussian policy on the same features by reward-weighted regression,
  2000 flights;
* ``contextual_gp``: contextual GP-UCB over the same features and ``t_o``, 2000 flights;
* ``ppo``: PPO choosing ``t_o`` once per flight, 3072 flights (two envs);
* ``ppo_adaptive``: PPO re-choosing ``t_o`` every 0.25 s on ``FlightTimeAdaptive-v0``, 40,000 decisions.

Then ``evaluate.py policies --policy`` (all five) on ``random:200`` of ``--seed 2026``'s test stream, against
LQR, MPC, the NMPC, the fixed grid, the best fixed ``t_o`` of a 200-scenario tuning set, the oracle
(0.25-s grid; ``--oracle-step 0.5`` for the NMPC, whose flights cost about five times the cascade's, the grid
its landscape was measured on) and the full-information fits, into
``results/agents/<controller>-<reward>`` (``<controller>-<sampler>-<reward>`` off the default sampler). The
settings were fixed before any run: the step counts of the earlier runs in the README, the
evaluation of the landscape study. A finished run (its model file present) or evaluation (its
``results.json``) is kept and not flown again; one stopped part-way is continued (``train.py
--resume`` from its last checkpoint, ``evaluate.py policies --resume`` reusing its flown scenarios), so a
study longer than a session runs in pieces; nothing is overwritten.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from impc_gym.core.scenarios import SAMPLER_PRESETS, ScenarioSampler  # noqa: E402
from impc_gym.experiments.evaluation.evaluation_report import agent_table  # noqa: E402

AGENTS: dict[str, list[str]] = {
    "linucb": ["--agent", "linucb", "--steps", "2000"],
    "linear_gaussian": ["--agent", "linear_gaussian", "--steps", "2000"],
    "contextual_gp": ["--agent", "contextual_gp", "--steps", "2000"],
    "ppo": ["--agent", "ppo", "--steps", "3072", "--n-envs", "2"],
    "ppo_adaptive": ["--agent", "ppo", "--env", "impc_gym/FlightTimeAdaptive-v0", "--steps", "40000", "--n-envs", "2",
                     "--checkpoint-every", "4000"],
}
"""Each agent's ``train.py`` arguments besides the env config, seed and output."""

CONTROLLERS: dict[str, dict] = {
    "damped": {},
    "paper_literal": {"controller_settings": {"preset": "paper_literal"}},
    "nmpc": {"controller": "nmpc"},
    "tuned": {"controller_settings": {"preset": "tuned_impc"}},
    "nmpc_tuned": {"controller": "nmpc", "controller_settings": {"preset": "tuned_impc"}},
}
"""The env config of each controller (besides the reward): ``tuned`` and ``nmpc_tuned`` are the fair
protocol's best fixed ``J_i`` (docs/baselines.md), whose tuned ``alpha`` and ``q_i`` the agents keep."""

IN_FLIGHT_AGENTS = ("ppo_adaptive",)
"""The agents of ``FlightTimeAdaptive-v0``: on a sampler of measured targets their env config adds
``target_estimate`` (what the controller has seen of the target's acceleration), which the
once-per-flight env does not take."""

REWARDS = ("flight_time", "settling_time", "iae", "itae")


def env_config(controller: str, reward: str, sampler: str, folder: Path, in_flight: bool = False) -> Path:
    """Write (once) and return the env config of one setting: the controller's keys, the reward and
    the scenario sampler (``ScenarioSampler.preset`` name; ``default`` adds no key); ``in_flight``: the
    config of :data:`IN_FLIGHT_AGENTS`, with ``target_estimate`` on a sampler of measured targets."""
    path = folder / ("env_config_in_flight.yml" if in_flight else "env_config.yml")
    config = {**CONTROLLERS[controller], "reward": reward, **({} if sampler == "default" else {"scenario_sampler": sampler})}
    if in_flight and ScenarioSampler.preset(sampler).target_knowledge == "measured":
        config["target_estimate"] = True
    if path.exists():
        if yaml.safe_load(path.read_text()) != config:
            raise SystemExit(f"{path}: holds another setting than {config}; move it away first")
        return path
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def finished(run: Path) -> bool:
    """Whether ``run`` holds a trained agent (``train.py`` writes its model last)."""
    return (run / "model.json").exists() or (run / "model.zip").exists()


def run(command: list[str]) -> None:
    print("+", " ".join(command), flush=True)
    subprocess.run(command, cwd=ROOT, check=True)


def study(controller: str, reward: str, sampler: str, agents: list[str], runs: Path, results: Path,
          workers: int, oracle_step: float = 0.25, evaluate: bool = True) -> None:
    """Train ``agents`` for one (controller, reward, sampler) and, if ``evaluate``, evaluate them
    together with the oracle on a grid of ``oracle_step`` seconds."""
    setting = f"{controller}-{reward}" if sampler == "default" else f"{controller}-{sampler}-{reward}"
    folder = runs / setting
    for agent in agents:
        config = env_config(controller, reward, sampler, folder, in_flight=agent in IN_FLIGHT_AGENTS)
        out = folder / agent
        if finished(out):
            print(f"{out}: trained, kept", flush=True)
        elif (out / "config.yml").exists():  # stopped part-way: continued from its last checkpoint
            run([sys.executable, "train.py", "--resume", "--out", str(out), "--no-progress-bar"])
        else:
            run([sys.executable, "train.py", *AGENTS[agent], "--random-scenarios", "--env-config", str(config),
                 "--seed", "1", "--out", str(out), "--no-progress-bar"])
    if not evaluate:
        return
    evaluation = results / setting
    if (evaluation / "results.json").exists():
        print(f"{evaluation}: evaluated, kept", flush=True)
        return
    policies = [arg for agent in agents for arg in ("--policy", str(folder / agent))]
    resume = ["--resume"] if evaluation.exists() else []  # stopped part-way: its flown scenarios are reused
    run([sys.executable, "evaluate.py", "policies", *policies, "--scenarios", "random:200", "--seed", "2026", "--tuning", "200",
         "--oracle-step", f"{oracle_step:g}", "--no-bound", "--workers", str(workers), "--no-progress", *resume,
         "--out", str(evaluation)])


def table(results: Path) -> str:
    """The agent study's table (:func:`~impc_gym.experiments.evaluation.evaluation_report.agent_table`) of every
    evaluation under ``results``."""
    return agent_table({path.parent.name: json.loads(path.read_text()) for path in sorted(results.glob("*/results.json"))})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--controller", nargs="+", choices=sorted(CONTROLLERS), default=["damped"])
    parser.add_argument("--reward", nargs="+", choices=REWARDS, default=["flight_time", "settling_time"])
    parser.add_argument("--sampler", choices=sorted(SAMPLER_PRESETS), default="default",
                        help="scenario sampler of training and evaluation (ScenarioSampler.preset)")
    parser.add_argument("--agents", nargs="+", choices=sorted(AGENTS), default=list(AGENTS))
    parser.add_argument("--runs", type=Path, default=Path("runs/study"),
                        help="folder of the training runs (relative: to the checkout)")
    parser.add_argument("--results", type=Path, default=Path("results/agents"),
                        help="folder of the evaluations (relative: to the checkout)")
    parser.add_argument("--workers", type=int, default=2, help="processes of each evaluation")
    parser.add_argument("--oracle-step", type=float, default=0.25,
                        help="the oracle's t_o grid step (s); 0.5 for the NMPC, as its landscape")
    parser.add_argument("--train-only", action="store_true",
                        help="train, do not evaluate (e.g. to train one setting's agents in parallel processes)")
    parser.add_argument("--table", action="store_true", help="only print the table of the evaluations in --results")
    args = parser.parse_args(argv)
    if args.table:
        print(table(ROOT / args.results))
        return
    for controller in args.controller:
        for reward in args.reward:
            study(controller, reward, args.sampler, args.agents, ROOT / args.runs, ROOT / args.results, args.workers,
                  args.oracle_step, evaluate=not args.train_only)


if __name__ == "__main__":
    main()
