# t_o = clip(w . phi + b + sigma eps), reward-weighted regression per batch; meant for --random-scenarios.
# A batch is several times the 18 parameters (1 + 17 features): smaller ones fit the noise.
impc_gym/FlightTime-v0:
  init_t_o: 3.0
  init_sigma: 2.0
  batch_size: 100
  temperature: 0.5
  trust: 1.0
  min_sigma: 0.1
