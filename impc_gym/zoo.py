"""``python -m impc_gym.zoo COMMAND ...``: rl-zoo3's ``train``, ``enjoy`` and ``record_video`` on these envs.

    python -m impc_gym.zoo train --algo ppo --env impc_gym/FlightTime-v0 -conf hyperparams/ppo.yml -n 3072
    python -m impc_gym.zoo enjoy --algo ppo --env impc_gym/FlightTime-v0 -f logs -n 5 --no-render
    python -m impc_gym.zoo record_video --algo ppo --env impc_gym/FlightTime-v0 -f logs -n 5 -o videos

Each runs rl-zoo3's own module with the arguments as given, after two things rl-zoo3 lacks for a
package's envs:

* the envs are registered (``import impc_gym``): ``record_video`` has no ``--gym-packages``;
* ``record_video`` makes its env with the ``env_kwargs`` of the run's command line (``args.yml``)
  only, not those of its hyperparameters (``config.yml``), so a PPO trained with the shipped
  ``env_kwargs: {normalize_action: true, ...}`` fails on "Action spaces do not match"; without an
  ``--env-kwargs`` of yours, the run's ``config.yml`` ``env_kwargs`` are passed as ``--env-kwargs``
  (read as plain YAML, :func:`agents.foreign.read_zoo_yaml`).
"""

from __future__ import annotations

import argparse
import runpy
import sys
from pathlib import Path

import impc_gym  # noqa: F401  (registers the envs)
from agents.foreign import read_zoo_yaml

COMMANDS = ("train", "enjoy", "record_video")


def trained_env_kwargs(argv: list[str]) -> list[str]:
    """``["--env-kwargs", "key:value", ...]`` of the ``env_kwargs`` in ``config.yml`` of the run that
    rl-zoo3's ``record_video`` will load for ``argv`` (its own defaults and ``get_model_path``), or
    ``[]`` when that run has none (rl-zoo3 then reports a missing run itself)."""
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import get_model_path

    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--env", type=EnvironmentName, default="CartPole-v1")
    parser.add_argument("-f", "--folder", default="rl-trained-agents")
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--exp-id", type=int, default=0)
    parser.add_argument("--load-best", action="store_true")
    parser.add_argument("--load-checkpoint", type=int)
    parser.add_argument("--load-last-checkpoint", action="store_true")
    args, _ = parser.parse_known_args(argv)
    try:
        _, _, log_path = get_model_path(args.exp_id, args.folder, args.algo, args.env, args.load_best,
                                        args.load_checkpoint, args.load_last_checkpoint)
    except (AssertionError, ValueError, OSError):  # no such run: rl-zoo3 says so with its own message
        return []
    config = Path(log_path) / args.env / "config.yml"
    kwargs = read_zoo_yaml(config).get("env_kwargs") if config.is_file() else None
    return ["--env-kwargs", *(f"{key}:{value!r}" for key, value in kwargs.items())] if kwargs else []


def main(argv: list[str] | None = None) -> int:
    """Run rl-zoo3's ``COMMAND`` (:data:`COMMANDS`) with the rest of ``argv`` (module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        print(f"usage: python -m impc_gym.zoo {{{','.join(COMMANDS)}}} [rl-zoo3's arguments]\n{__doc__.split(chr(10))[0]}",
              file=sys.stderr)
        return 2
    command, rest = argv[0], argv[1:]
    if command == "record_video" and "--env-kwargs" not in rest:
        rest += trained_env_kwargs(rest)
    sys.argv = [f"rl_zoo3.{command}", *rest]
    runpy.run_module(f"rl_zoo3.{command}", run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
