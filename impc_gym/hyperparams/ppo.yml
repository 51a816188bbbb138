# SB3 PPO; the env is made with normalize_action=True. One-step episodes: gamma does not matter there.
impc_gym/FlightTime-v0:
  n_steps: 64
  batch_size: 64
  n_epochs: 10
  learning_rate: 0.0003
  ent_coef: 0.0
impc_gym/FlightTimeAdaptive-v0:
  n_steps: 128
  batch_size: 64
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 1.0
