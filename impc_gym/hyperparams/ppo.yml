# SB3 PPO, in rl-zoo3's format (python -m rl_zoo3.train --algo ppo --env impc_gym/FlightTime-v0
# --gym-packages impc_gym -conf <this file>). The env is made with normalize_action=True
# on random scenarios (scenario_sampler: true: those evaluate.py policies --scenarios random:N draws; train.py reads it
# as --random-scenarios).
# n_timesteps: the budgets of the README's agent study. One-step episodes: gamma does not matter there.
impc_gym/FlightTime-v0:
  n_timesteps: 3072
  policy: MlpPolicy
  normalize: false
  env_kwargs:
    normalize_action: true
    scenario_sampler: true
  n_steps: 64
  batch_size: 64
  n_epochs: 10
  learning_rate: 0.0003
  ent_coef: 0.0
impc_gym/FlightTimeAdaptive-v0:
  n_timesteps: 40000
  policy: MlpPolicy
  normalize: false
  env_kwargs:
    normalize_action: true
    scenario_sampler: true
  n_steps: 128
  batch_size: 64
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 1.0
