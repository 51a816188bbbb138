"""Train PPO on FlightTime-v0 with plain stable-baselines3: python examples/train_ppo_sb3.py [STEPS]"""

import sys

import gymnasium as gym
from stable_baselines3 import PPO

import impc_gym  # noqa: F401  (registers the envs)

env = gym.make("impc_gym/FlightTime-v0", scenario_sampler=True, normalize_action=True)
model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0).learn(int(sys.argv[1]) if len(sys.argv) > 1 else 3072)
obs, _ = env.reset(seed=1)
action, _ = model.predict(obs, deterministic=True)
print(f"t_o = {env.unwrapped.t_o_from_action(action)[0]:.2f} s, flight time {env.step(action)[4]['flight_time']} s")
