impc_gym/FlightTime-v0:
  init_mean: 3.0
  init_std: 2.5
  pop_size: 10
  elite_frac: 0.3
  weighting: elite
  smoothing: 0.8
  min_std: 0.05
