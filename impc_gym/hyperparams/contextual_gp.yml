# Contextual GP-UCB over [standardised scenario features, t_o]; meant for --random-scenarios.
# Kernel hyperparameters refitted every 25 pulls on the latest 400; the floor as LinUCB's, so that a
# rare crash penalty does not set the kernel's amplitude.
impc_gym/FlightTime-v0:
  t_o_points: 96
  n_initial: 20
  refit_every: 25
  max_fit_points: 400
  beta_scale: 0.2
  delta: 0.1
  reward_floor: -15.0
  n_standardize: 200
