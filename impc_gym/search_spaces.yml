# The hyperparameter search spaces of `train.py --tune` (impc_gym.experiments.training.sweeps), per agent: each entry is a
# hyperparameter of the agent's constructor with its Optuna distribution:
#   {type: float, low, high, log: true|false}, {type: int, low, high, log}, {type: categorical, choices: [...]}.
# Hyperparameters not listed keep the value of the agent's hyperparams/<agent>.yml (or --config).
# The ranges span about a decade around those defaults, inside what each agent's constructor accepts;
# they are fixed here, before any search, and not narrowed after seeing results.
epsilon_greedy:
  epsilon: {type: float, low: 0.01, high: 0.5, log: true}
  decay: {type: float, low: 0.95, high: 1.0, log: false}
ucb:
  c: {type: float, low: 0.05, high: 2.0, log: true}
thompson:
  mu0: {type: float, low: -10.0, high: 0.0, log: false}
  kappa0: {type: float, low: 0.0001, high: 1.0, log: true}
  beta0: {type: float, low: 0.1, high: 10.0, log: true}
linucb:
  alpha: {type: float, low: 0.01, high: 3.0, log: true}
  ridge: {type: float, low: 0.01, high: 10.0, log: true}
  reward_floor: {type: float, low: -30.0, high: -5.0, log: false}
cem:
  init_std: {type: float, low: 0.5, high: 5.0, log: true}
  pop_size: {type: int, low: 4, high: 30, log: false}
  elite_frac: {type: float, low: 0.1, high: 0.5, log: false}
  smoothing: {type: float, low: 0.3, high: 1.0, log: false}
linear_gaussian:
  init_sigma: {type: float, low: 0.5, high: 4.0, log: true}
  batch_size: {type: int, low: 20, high: 200, log: true}
  temperature: {type: float, low: 0.1, high: 2.0, log: true}
contextual_gp:
  beta_scale: {type: float, low: 0.02, high: 2.0, log: true}
  refit_every: {type: int, low: 10, high: 100, log: true}
ppo:
  learning_rate: {type: float, low: 0.00003, high: 0.003, log: true}
  n_steps: {type: categorical, choices: [64, 128, 256]}
  ent_coef: {type: float, low: 0.00001, high: 0.01, log: true}
sac:
  learning_rate: {type: float, low: 0.00003, high: 0.003, log: true}
  batch_size: {type: categorical, choices: [32, 64, 128]}
