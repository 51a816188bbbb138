"""``python -m impc_gym``: what the package offers and how to start."""

from __future__ import annotations

import sys
from pathlib import Path

import impc_gym
from agents import AGENT_NAMES
from impc_gym.envs import ENV_IDS

PACKAGE = Path(__file__).resolve().parent


def overview() -> str:
    """The text ``python -m impc_gym`` prints: version, envs, agents, commands, shipped files."""
    hyperparams = PACKAGE / "hyperparams"
    env_configs = PACKAGE / "env_configs"
    lines = [
        f"impc_gym {impc_gym.__version__}: learning the time parameter t_o of a time-optimal MPC (IMPC) for a quadrotor",
        "",
        "Environments (registered by `import impc_gym`, or gymnasium.make(\"impc_gym:<id>\") without an import):",
        *(f"  {env_id:40s} {cls.__name__}" for env_id, cls in ENV_IDS.items()),
        "  gymnasium.make_vec(<id>, num_envs=N): the native vector env (same-step autoreset)",
        "",
        f"Agents: {', '.join(AGENT_NAMES)} (ppo, sac and contextual_gp need the train extra: "
        "pip install 'impc-gym[train]')",
        "",
        "Commands:",
        "  impc-train --agent ucb --steps 300 --out runs/ucb       train an agent (impc-train --help)",
        "  impc-train --algo ppo --random-scenarios -n 3072 --eval-every 512 --tensorboard",
        "  impc-evaluate --quick --out results/quick                the paper's experiment, a 3-s smoke run",
        "  impc-evaluate policies --policy runs/ucb --scenarios random:50    learned t_o vs fixed t_o, MPC, LQR, oracle",
        "  impc-plot runs/ucb [runs/...] --out curves.png           learning curves from progress.csv / eval.csv",
        "  impc-tune --controller lqr --out runs/tune-lqr           tune a baseline by the one protocol (impc-tune --help)",
        "",
        f"Hyperparameters (rl-zoo3 format, keyed by env id): {hyperparams}",
        f"  {', '.join(sorted(p.stem for p in hyperparams.glob('*.yml')))}",
        f"Env configs (--env-config NAME): {', '.join(sorted(p.stem for p in env_configs.glob('*.yml')))} in {env_configs}",
        "",
        "rl-zoo3 (pip install 'impc-gym[zoo]'):",
        "  python -m rl_zoo3.train --algo ppo --env impc_gym/FlightTime-v0 --gym-packages impc_gym \\",
        f"      -conf {hyperparams / 'ppo.yml'} -n 2000 -f logs",
        "  python -m impc_gym.zoo record_video --algo ppo --env impc_gym/FlightTime-v0 -f logs -n 5 -o videos",
        "",
        "CleanRL: python examples/cleanrl_ppo.py (a checkout), then",
        "  impc-evaluate policies --policy \"examples/cleanrl_ppo.py:CleanRLActor?path=runs/<run>/actor.pt\" --quick",
    ]
    return "\n".join(lines)


def main() -> int:
    """Print :func:`overview`."""
    print(overview())
    return 0


if __name__ == "__main__":
    sys.exit(main())
