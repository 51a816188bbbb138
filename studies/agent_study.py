"""The agent study: agents that choose ``t_o`` trained per (controller, reward) on random scenarios,
then scored by ``evaluate.py --policy`` on 200 held-out scenarios.

    python studies/agent_study.py                                    # damped x {flight_time, settling_time}
    python studies/agent_study.py --controller damped --reward iae   # one setting
    python studies/agent_study.py --controller nmpc paper_literal --reward flight_time
    python studies/agent_study.py --controller nmpc --sampler wide --reward settling_time --oracle-step 0.5

For each setting, four agents, each with the package's default hyperparameters
(``impc_gym/hyperparams/``) and training seed 1, in ``runs/study/<controller>-<reward>/<agent>``:

* ``linucb``: disjoint LinUCB on the scenario's features, 2000 flights;
* ``linear_gaussian``: a linear-Gaussian policy on the same features by reward-weighted regression,
  2000 flights;
* ``ppo``: PPO choosing ``t_o`` once per flight, 3072 flights (two envs);
* ``ppo_adaptive``: PPO re-choosing ``t_o`` every 0.25 s on ``FlightTimeAdaptive-v0``, 40,000 decisions.

Then ``evaluate.py --policy`` (all four) on ``random:200`` of ``--seed 2026``'s test stream, against
LQR, MPC, the NMPC, the fixed grid, the best fixed ``t_o`` of a 200-scenario tuning set, the oracle
(0.25-s grid; ``--oracle-step 0.5`` for the NMPC, whose flights cost about five times the cascade's, the grid
its landscape was measured on) and the full-information fits, into
``results/agents/<controller>-<reward>`` (``<controller>-<sampler>-<reward>`` off the default sampler). The
settings were fixed before any run: the step counts of the earlier runs in the README, the
evaluation of the landscape study. A finished run (its model file present) or evaluation (its
``results.json``) is kept and not flown again; one stopped part-way is continued (``train.py
--resume`` from its last checkpoint, ``evaluate.py --resume`` reusing its flown scenarios), so a
study longer than a session runs in pieces; nothing is overwritten.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

AGENTS: dict[str, list[str]] = {
    "linucb": ["--agent", "linucb", "--steps", "2000"],
    "linear_gaussian": ["--agent", "linear_gaussian", "--steps", "2000"],
    "ppo": ["--agent", "ppo", "--steps", "3072", "--n-envs", "2"],
    "ppo_adaptive": ["--agent", "ppo", "--env", "impc_gym/FlightTimeAdaptive-v0", "--steps", "40000", "--n-envs", "2",
                     "--checkpoint-every", "4000"],
}
"""Each agent's ``train.py`` arguments besides the env config, seed and output."""

CONTROLLERS: dict[str, dict] = {
    "damped": {},
    "paper_literal": {"controller_settings": {"preset": "paper_literal"}},
    "nmpc": {"controller": "nmpc"},
}
"""The env config of each controller (besides the reward)."""

REWARDS = ("flight_time", "settling_time", "iae", "itae")


def env_config(controller: str, reward: str, sampler: str, folder: Path) -> Path:
    """Write (once) and return the env config of one setting: the controller's keys, the reward and
    the scenario sampler (``ScenarioSampler.preset`` name; ``default`` adds no key)."""
    import yaml

    path = folder / "env_config.yml"
    config = {**CONTROLLERS[controller], "reward": reward, **({} if sampler == "default" else {"scenario_sampler": sampler})}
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
    config = env_config(controller, reward, sampler, folder)
    for agent in agents:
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
    run([sys.executable, "evaluate.py", *policies, "--scenarios", "random:200", "--seed", "2026", "--tuning", "200",
         "--oracle-step", f"{oracle_step:g}", "--no-bound", "--workers", str(workers), "--no-progress", *resume,
         "--out", str(evaluation)])


TABLE_ROWS = ("linucb", "linear_gaussian", "ppo", "ppo_adaptive", "contextual_knn", "contextual_fit", "best_fixed",
              "oracle", "mpc", "lqr", "nmpc")
"""The rows of :func:`table`, each shown when its evaluation has it (an agent's is its run folder's ``policy:`` row)."""


def _interval(stat: dict | None, sign: bool = True) -> str:
    """``mean [lo, hi]`` of a summary statistic, two decimals (empty when absent)."""
    if stat is None:
        return ""
    form = "{:+.2f}" if sign else "{:.2f}"
    return f"{form.format(stat['mean'])} [{form.format(stat['lo'])}, {form.format(stat['hi'])}]"


def table(results: Path) -> str:
    """A markdown table of every evaluation under ``results``: per method, mean reward, reach rate,
    paired differences to the best fixed ``t_o`` and to the MPC, and the share of the oracle's gain
    over the best fixed ``t_o`` that it captures (mean [95 % CI] over the 200 scenarios)."""
    lines = ["| setting | method | reward | reached | Δ vs best fixed | Δ vs MPC | oracle gain captured |",
             "|---|---|---|---|---|---|---|"]
    for path in sorted(results.glob("*/results.json")):
        data = json.loads(path.read_text())
        summary = data["summary"]
        for row in TABLE_ROWS:
            key = f"policy:{row}" if row in AGENTS else row
            if key not in summary:
                continue
            stats = summary[key]
            label = f"{row} (`t_o = {data['tuning']['best_fixed_t_o']:g}`)" if row == "best_fixed" else row
            gain = stats.get("oracle_gain_share")
            share = f"{100 * gain['mean']:.0f} % [{100 * gain['lo']:.0f}, {100 * gain['hi']:.0f}]" if gain else ""
            lines.append(f"| {path.parent.name} | {label} | {_interval(stats['reward'], sign=False)} | "
                         f"{100 * stats['success_rate']['mean']:.0f} % | {_interval(stats.get('diff_vs_best_fixed'))} | "
                         f"{_interval(stats.get('diff_vs_mpc'))} | {share} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--controller", nargs="+", choices=sorted(CONTROLLERS), default=["damped"])
    parser.add_argument("--reward", nargs="+", choices=REWARDS, default=["flight_time", "settling_time"])
    parser.add_argument("--sampler", choices=["default", "wide"], default="default",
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
