"""A checkpoint of CleanRL's own ppo_continuous_action.py evaluated by evaluate.py policies --policy against the baselines.

    python examples/cleanrl_policy.py                              # writes runs/cleanrl/FlightTime-v0.cleanrl_model
    python evaluate.py policies --policy examples/cleanrl_policy.py:CleanRLPolicy --scenarios random:20 --out /tmp/c
    python evaluate.py policies --policy "examples/cleanrl_policy.py:CleanRLPolicy?checkpoint=runs/RUN/ppo_continuous_action.cleanrl_model"
    python examples/cleanrl_policy.py --env impc_gym/FlightTimeAdaptive-v0   # the re-choosing env
    python evaluate.py policies --policy examples/cleanrl_policy.py:CleanRLAdaptivePolicy --scenarios random:20 --out /tmp/a

``Agent`` mirrors the network of CleanRL's ``ppo_continuous_action.py`` (``critic`` and ``actor_mean``
MLPs of 64 tanh units, orthogonal ``layer_init``, a state-independent ``actor_logstd``), so the
``.cleanrl_model`` that script saves (``torch.save(agent.state_dict(), ...)``) loads into it. Run
without arguments, this file saves an initialised, untrained agent of that layout (seeded) in the
place the policy classes read by default; ``?checkpoint=FILE`` names your run's file (CleanRL writes
it into a timestamped folder). Train on ``impc_gym/FlightTimeNormalized-v0`` (the action is t_o
mapped onto [-1, 1]). CleanRL's ``NormalizeObservation`` statistics are not part of its checkpoint,
while its ppo_continuous_action.py always trains behind that wrapper: these classes act on raw
observations and say so in one line on stderr. ``examples/cleanrl_ppo.py`` is the package's
CleanRL-layout PPO whose checkpoint carries its statistics.

The policy classes are your code as far as evaluate.py is concerned: it imports this file, makes the
class without arguments and calls it with each observation; ``env_id`` and ``env_kwargs`` say which
env it acts in (agents/foreign.py).
"""

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """CleanRL's ppo_continuous_action.py ``Agent`` for ``n_obs`` observations and ``n_act`` actions."""

    def __init__(self, n_obs: int, n_act: int):
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                    nn.Tanh(), layer_init(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                        nn.Tanh(), layer_init(nn.Linear(64, n_act), std=0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, n_act))


class CleanRLPolicy:
    """The deterministic action (``actor_mean``) of a CleanRL checkpoint on FlightTime-v0."""

    env_id = "impc_gym/FlightTime-v0"
    env_kwargs = {"normalize_action": True}
    checkpoint = Path("runs/cleanrl/FlightTime-v0.cleanrl_model")

    def __init__(self, checkpoint: str | None = None):
        checkpoint = Path(checkpoint) if checkpoint else self.checkpoint
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
        print(f"{checkpoint}: a CleanRL checkpoint holds no NormalizeObservation statistics; acting on raw "
              f"observations (wrong if its run normalised them)", file=sys.stderr)
        n_act, n_obs = state["actor_mean.4.weight"].shape[0], state["actor_mean.0.weight"].shape[1]
        self.agent = Agent(n_obs, n_act)
        self.agent.load_state_dict(state)
        self.agent.eval()

    def __call__(self, obs) -> np.ndarray:
        with torch.no_grad():
            return self.agent.actor_mean(torch.as_tensor(obs, dtype=torch.float32)).numpy()


class CleanRLAdaptivePolicy(CleanRLPolicy):
    """The same on FlightTimeAdaptive-v0, choosing t_o at every decision of the flight."""

    env_id = "impc_gym/FlightTimeAdaptive-v0"
    checkpoint = Path("runs/cleanrl/FlightTimeAdaptive-v0.cleanrl_model")


if __name__ == "__main__":
    import gymnasium as gym

    import impc_gym  # noqa: F401  (registers the envs)

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default=CleanRLPolicy.env_id, choices=[CleanRLPolicy.env_id, CleanRLAdaptivePolicy.env_id])
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    policy = CleanRLPolicy if args.env == CleanRLPolicy.env_id else CleanRLAdaptivePolicy
    env = gym.make(args.env, **policy.env_kwargs)
    torch.manual_seed(args.seed)
    agent = Agent(env.observation_space.shape[0], env.action_space.shape[0])
    policy.checkpoint.parent.mkdir(parents=True, exist_ok=True)
    torch.save(agent.state_dict(), policy.checkpoint)
    print(f"wrote {policy.checkpoint} (an untrained Agent of CleanRL's layout for {args.env})")
