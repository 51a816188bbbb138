"""A CleanRL-style loop over the native vector env: every flight is one logged episode.

    python examples/vector_episodes.py --num-envs 4 --steps 3

``gym.make_vec`` of an impc_gym id returns the package's vector env, whose same-step autoreset gives
every step a flight's reward (gymnasium's default next-step autoreset would put a reset step of
reward 0 between flights). gymnasium's ``RecordEpisodeStatistics`` then reports one episode per
flight, as CleanRL's scripts log them. The actions are random t_o values in [-1, 1] (the
normalised-action id).
"""

import argparse

import gymnasium as gym
import numpy as np

import impc_gym  # noqa: F401  (registers the envs)

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="impc_gym/FlightTimeNormalized-v0")
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    envs = gym.wrappers.vector.RecordEpisodeStatistics(
        gym.make_vec(args.env_id, num_envs=args.num_envs, scenario_sampler=True))
    envs.reset(seed=args.seed)
    envs.action_space.seed(args.seed)
    global_step = 0
    for _ in range(args.steps):
        _, rewards, terminations, truncations, infos = envs.step(envs.action_space.sample())
        global_step += args.num_envs
        for i in np.flatnonzero(infos.get("_episode", [])):
            flight = infos["final_info"]
            print(f"global_step={global_step}, episodic_return={infos['episode']['r'][i]:.3f}, "
                  f"t_o={flight['t_o'][i]:.2f}, reached={bool(flight['reached'][i])}")
    envs.close()
