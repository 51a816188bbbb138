"""PPO in CleanRL's single-file layout (ppo_continuous_action.py) on the package's native vector env.

    python examples/cleanrl_ppo.py --total-timesteps 4096                 # writes runs/<run name>/actor.pt
    python evaluate.py policies --policy "examples/cleanrl_ppo.py:CleanRLActor?path=runs/<run name>/actor.pt" --quick
    python examples/cleanrl_ppo.py --env-id impc_gym/FlightTimeAdaptiveNormalized-v0 --num-steps 128
    python evaluate.py policies --policy "examples/cleanrl_ppo.py:CleanRLAdaptiveActor?path=runs/<run name>/actor.pt" --quick

What differs from CleanRL's script, and why:

* the envs are ``gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")``, the
  package's native vector env with same-step autoreset: gymnasium's default next-step autoreset
  would make every other step of the one-step ``FlightTime`` episodes a reset step of reward 0;
* the env id is a normalised-action one (``impc_gym/FlightTimeNormalized-v0``: the action in
  [-1, 1] mapped onto the t_o range), so no env kwargs are needed;
* the observations are normalised here with gymnasium's ``RunningMeanStd`` (as CleanRL's
  ``NormalizeObservation`` does, clipped to +-10), because gymnasium's vector ``NormalizeObservation``
  accepts next-step autoreset only; the statistics are saved in the checkpoint with the actor;
* ``--random-scenarios`` (default on) trains on the random scenarios ``evaluate.py`` scores on.

Every finished episode (every flight, on ``FlightTime``) is printed and, with ``--tensorboard``,
logged as ``charts/episodic_return``. The checkpoint is a torch file of tensors, numbers and strings
(read with ``torch.load(weights_only=True)``): ``actor_mean`` (the state dict), ``obs_mean``,
``obs_var``, ``obs_epsilon``, ``obs_clip``, ``normalize_observation`` and ``env_id``. ``CleanRLActor``
below is what ``evaluate.py policies --policy FILE.py:NAME?path=...`` makes of it; a checkpoint whose run
normalised observations but that holds no statistics is refused.
"""

from __future__ import annotations

import argparse
import dataclasses
import random
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers.utils import RunningMeanStd
from torch import nn, optim
from torch.distributions.normal import Normal

import impc_gym  # noqa: F401  (registers the envs)


@dataclass
class Args:
    exp_name: str = "cleanrl_ppo"
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    tensorboard: bool = False
    """log to runs/<run name> with TensorBoard"""
    save_path: str = ""
    """where the actor checkpoint goes (default runs/<run name>/actor.pt)"""

    env_id: str = "impc_gym/FlightTimeNormalized-v0"
    """the id of the environment (a normalised-action id)"""
    random_scenarios: bool = True
    """train on the scenario sampler's random scenarios (else the paper's circle every episode)"""
    total_timesteps: int = 4096
    """total timesteps of the experiments"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizer"""
    num_envs: int = 8
    """the number of lanes of the vector env"""
    num_steps: int = 32
    """the number of steps to run in each environment per policy rollout"""
    anneal_lr: bool = True
    """Toggle learning rate annealing for policy and value networks"""
    gamma: float = 0.99
    """the discount factor gamma"""
    gae_lambda: float = 0.95
    """the lambda for the general advantage estimation"""
    num_minibatches: int = 4
    """the number of mini-batches"""
    update_epochs: int = 10
    """the K epochs to update the policy"""
    norm_adv: bool = True
    """Toggles advantages normalization"""
    clip_coef: float = 0.2
    """the surrogate clipping coefficient"""
    clip_vloss: bool = True
    """Toggles whether or not to use a clipped loss for the value function"""
    ent_coef: float = 0.0
    """coefficient of the entropy"""
    vf_coef: float = 0.5
    """coefficient of the value function"""
    max_grad_norm: float = 0.5
    """the maximum norm for the gradient clipping"""
    obs_clip: float = 10.0
    """normalised observations are clipped to +-obs_clip"""

    # to be filled in runtime
    batch_size: int = 0
    minibatch_size: int = 0
    num_iterations: int = 0


def parse_args(argv: list[str] | None = None) -> Args:
    """``Args`` from the command line, one ``--kebab-case`` option per field (tyro's spelling)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for field in dataclasses.fields(Args):
        if field.name in ("batch_size", "minibatch_size", "num_iterations"):
            continue
        flag = "--" + field.name.replace("_", "-")
        if field.type in ("bool", bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=field.default)
        else:
            kind = {"int": int, "float": float, "str": str}[str(field.type)]
            parser.add_argument(flag, type=kind, default=field.default)
    return Args(**vars(parser.parse_args(argv)))


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, n_obs: int, n_act: int):
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                    nn.Tanh(), layer_init(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                        nn.Tanh(), layer_init(nn.Linear(64, n_act), std=0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, n_act))

    def get_value(self, x):
        return self.critic(x)

    def get_action_and_value(self, x, action=None):
        action_mean = self.actor_mean(x)
        action_std = torch.exp(self.actor_logstd.expand_as(action_mean))
        probs = Normal(action_mean, action_std)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


def normalize(obs: np.ndarray, rms: RunningMeanStd, epsilon: float, clip: float) -> np.ndarray:
    """CleanRL's observation normalisation: ``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``."""
    return np.clip((obs - rms.mean) / np.sqrt(rms.var + epsilon), -clip, clip).astype(np.float32)


OBS_EPSILON = 1e-8


def save_actor(path: Path, agent: Agent, rms: RunningMeanStd, args: Args) -> None:
    """The checkpoint ``CleanRLActor`` reads (module docstring)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"actor_mean": agent.actor_mean.state_dict(), "obs_mean": torch.as_tensor(rms.mean, dtype=torch.float64),
                "obs_var": torch.as_tensor(rms.var, dtype=torch.float64), "obs_epsilon": OBS_EPSILON,
                "obs_clip": args.obs_clip, "normalize_observation": True, "env_id": args.env_id}, path)


class CleanRLActor:
    """The deterministic action (``actor_mean``) of a checkpoint of this script, on the observation
    normalised with the checkpoint's statistics: ``evaluate.py policies --policy
    "examples/cleanrl_ppo.py:CleanRLActor?path=FILE"``.

    Args:
        path: the checkpoint (``actor.pt``).
    """

    env_id = "impc_gym/FlightTimeNormalized-v0"

    def __init__(self, path: str):
        state = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(state, dict) or "actor_mean" not in state:
            raise ValueError(f"{path}: not a checkpoint of examples/cleanrl_ppo.py (no actor_mean)")
        if state.get("env_id") != self.env_id:
            raise ValueError(f"{path}: trained on {state.get('env_id')!r}, not {self.env_id}; use the actor class of "
                             f"that env")
        self.normalized = bool(state.get("normalize_observation", False))
        if self.normalized and not all(k in state for k in ("obs_mean", "obs_var", "obs_epsilon", "obs_clip")):
            raise ValueError(f"{path}: its run normalised observations, but it holds no observation statistics")
        weights = state["actor_mean"]
        n_act, n_obs = weights["4.weight"].shape[0], weights["0.weight"].shape[1]
        self.actor = Agent(n_obs, n_act).actor_mean
        self.actor.load_state_dict(weights)
        self.actor.eval()
        if self.normalized:
            self.rms = RunningMeanStd(shape=(n_obs,))
            self.rms.mean, self.rms.var = state["obs_mean"].numpy(), state["obs_var"].numpy()
            self.epsilon, self.clip = float(state["obs_epsilon"]), float(state["obs_clip"])

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if self.normalized:
            obs = normalize(obs, self.rms, self.epsilon, self.clip)
        with torch.no_grad():
            return self.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()


class CleanRLAdaptiveActor(CleanRLActor):
    """The same for a checkpoint trained on ``impc_gym/FlightTimeAdaptiveNormalized-v0``."""

    env_id = "impc_gym/FlightTimeAdaptiveNormalized-v0"


def main(argv: list[str] | None = None) -> Path:
    args = parse_args(argv)
    args.batch_size = int(args.num_envs * args.num_steps)
    args.minibatch_size = int(args.batch_size // args.num_minibatches)
    args.num_iterations = max(1, args.total_timesteps // args.batch_size)
    run_name = f"{args.env_id.replace('/', '-')}__{args.exp_name}__{args.seed}__{int(time.time())}"
    save_path = Path(args.save_path or f"runs/{run_name}/actor.pt")
    writer = None
    if args.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(f"runs/{run_name}")

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cpu")

    # env setup: the native vector env (same-step autoreset), CleanRL's wrappers that accept it
    envs = gym.make_vec(args.env_id, num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                        scenario_sampler=args.random_scenarios)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    envs = gym.wrappers.vector.ClipAction(envs)
    envs = gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)
    envs = gym.wrappers.vector.TransformReward(envs, lambda reward: np.clip(reward, -10, 10))
    assert isinstance(envs.single_action_space, gym.spaces.Box), "only continuous action space is supported"
    obs_rms = RunningMeanStd(shape=envs.single_observation_space.shape)

    agent = Agent(int(np.prod(envs.single_observation_space.shape)), int(np.prod(envs.single_action_space.shape)))
    optimizer = optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    obs = torch.zeros((args.num_steps, args.num_envs) + envs.single_observation_space.shape).to(device)
    actions = torch.zeros((args.num_steps, args.num_envs) + envs.single_action_space.shape).to(device)
    logprobs = torch.zeros((args.num_steps, args.num_envs)).to(device)
    rewards = torch.zeros((args.num_steps, args.num_envs)).to(device)
    dones = torch.zeros((args.num_steps, args.num_envs)).to(device)
    values = torch.zeros((args.num_steps, args.num_envs)).to(device)

    global_step = 0
    start_time = time.time()
    raw_obs, _ = envs.reset(seed=args.seed)
    obs_rms.update(raw_obs)
    next_obs = torch.Tensor(normalize(raw_obs, obs_rms, OBS_EPSILON, args.obs_clip)).to(device)
    next_done = torch.zeros(args.num_envs).to(device)

    for iteration in range(1, args.num_iterations + 1):
        if args.anneal_lr:
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            optimizer.param_groups[0]["lr"] = frac * args.learning_rate

        for step in range(0, args.num_steps):
            global_step += args.num_envs
            obs[step] = next_obs
            dones[step] = next_done

            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
                values[step] = value.flatten()
            actions[step] = action
            logprobs[step] = logprob

            raw_obs, reward, terminations, truncations, infos = envs.step(action.cpu().numpy())
            next_done = np.logical_or(terminations, truncations)
            rewards[step] = torch.tensor(reward).to(device).view(-1)
            obs_rms.update(raw_obs)
            next_obs = torch.Tensor(normalize(raw_obs, obs_rms, OBS_EPSILON, args.obs_clip)).to(device)
            next_done = torch.Tensor(next_done).to(device)

            if "episode" in infos:  # one episode per flight on FlightTime
                for i in np.flatnonzero(infos["_episode"]):
                    print(f"global_step={global_step}, episodic_return={infos['episode']['r'][i]:.3f}")
                    if writer is not None:
                        writer.add_scalar("charts/episodic_return", infos["episode"]["r"][i], global_step)
                        writer.add_scalar("charts/episodic_length", infos["episode"]["l"][i], global_step)

        # bootstrap value if not done
        with torch.no_grad():
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards).to(device)
            lastgaelam = 0
            for t in reversed(range(args.num_steps)):
                if t == args.num_steps - 1:
                    nextnonterminal = 1.0 - next_done
                    nextvalues = next_value
                else:
                    nextnonterminal = 1.0 - dones[t + 1]
                    nextvalues = values[t + 1]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
            returns = advantages + values

        # flatten the batch
        b_obs = obs.reshape((-1,) + envs.single_observation_space.shape)
        b_logprobs = logprobs.reshape(-1)
        b_actions = actions.reshape((-1,) + envs.single_action_space.shape)
        b_advantages = advantages.reshape(-1)
        b_returns = returns.reshape(-1)
        b_values = values.reshape(-1)

        # Optimizing the policy and value network
        b_inds = np.arange(args.batch_size)
        clipfracs = []
        for _epoch in range(args.update_epochs):
            np.random.shuffle(b_inds)
            for start in range(0, args.batch_size, args.minibatch_size):
                mb_inds = b_inds[start:start + args.minibatch_size]
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb_inds], b_actions[mb_inds])
                logratio = newlogprob - b_logprobs[mb_inds]
                ratio = logratio.exp()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs += [((ratio - 1.0).abs() > args.clip_coef).float().mean().item()]
                mb_advantages = b_advantages[mb_inds]
                if args.norm_adv:
                    mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)
                pg_loss1 = -mb_advantages * ratio
                pg_loss2 = -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
                pg_loss = torch.max(pg_loss1, pg_loss2).mean()
                newvalue = newvalue.view(-1)
                if args.clip_vloss:
                    v_loss_unclipped = (newvalue - b_returns[mb_inds]) ** 2
                    v_clipped = b_values[mb_inds] + torch.clamp(newvalue - b_values[mb_inds], -args.clip_coef,
                                                                args.clip_coef)
                    v_loss_clipped = (v_clipped - b_returns[mb_inds]) ** 2
                    v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()
                else:
                    v_loss = 0.5 * ((newvalue - b_returns[mb_inds]) ** 2).mean()
                entropy_loss = entropy.mean()
                loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()

        if writer is not None:
            writer.add_scalar("losses/value_loss", v_loss.item(), global_step)
            writer.add_scalar("losses/policy_loss", pg_loss.item(), global_step)
            writer.add_scalar("losses/approx_kl", approx_kl.item(), global_step)
            writer.add_scalar("losses/clipfrac", np.mean(clipfracs), global_step)
            writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)

    save_actor(save_path, agent, obs_rms, args)
    print(f"wrote {save_path}; score it with: python evaluate.py policies --policy "
          f"\"examples/cleanrl_ppo.py:{'CleanRLAdaptiveActor' if 'Adaptive' in args.env_id else 'CleanRLActor'}"
          f"?path={save_path}\" --quick")
    envs.close()
    if writer is not None:
        writer.close()
    return save_path


if __name__ == "__main__":
    main()
