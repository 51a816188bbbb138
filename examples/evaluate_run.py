"""Load a train.py run and evaluate it with stable-baselines3's evaluate_policy.

    python train.py --agent linucb --random-scenarios --steps 600 --out runs/linucb
    python examples/evaluate_run.py runs/linucb [--episodes 20]
"""

import argparse

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from agents import load_agent
from impc_gym.experiments.common.run_config import RunConfig
from impc_gym.experiments.evaluation.policies import find_model, run_config

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("run", help="a train.py run directory")
parser.add_argument("--episodes", type=int, default=20, help="flights to evaluate")
args = parser.parse_args()

agent = load_agent(find_model(args.run))  # JSON, or JSON and tensors: nothing is unpickled
cfg = RunConfig.from_dict(run_config(args.run), f"{args.run}/config.yml")  # the env the run was trained on
env = Monitor(gym.make(cfg.env, **cfg.gym_kwargs()))
env.reset(seed=12345)  # scenarios the run did not train on (its seed streams are SeedSequence children)
mean, std = evaluate_policy(agent, env, n_eval_episodes=args.episodes, deterministic=True)
print(f"{cfg.agent} on {cfg.env}: reward {mean:.3f} +- {std:.3f} over {args.episodes} flights")
