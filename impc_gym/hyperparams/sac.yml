# SB3 SAC, in rl-zoo3's format (python -m rl_zoo3.train --algo sac ... -conf <this file>).
# The env is made with normalize_action=True
# on random scenarios (scenario_sampler: true: those evaluate.py policies --scenarios random:N draws; train.py reads it
# as --random-scenarios).
impc_gym/FlightTime-v0:
  n_timesteps: 3000
  policy: MlpPolicy
  normalize: false
  env_kwargs:
    normalize_action: true
    scenario_sampler: true
  learning_starts: 50
  batch_size: 64
  learning_rate: 0.0003
impc_gym/FlightTimeAdaptive-v0:
  n_timesteps: 40000
  policy: MlpPolicy
  normalize: false
  env_kwargs:
    normalize_action: true
    scenario_sampler: true
  learning_starts: 200
  batch_size: 64
  gamma: 1.0
