# Disjoint LinUCB on [1, standardised scenario features]; meant for --random-scenarios.
impc_gym/FlightTime-v0:
  grid: [0.5, 1.0, 1.5, 2.0, 2.4, 3.0, 4.0, 5.0, 7.0, 10.0]
  alpha: 1.0
  ridge: 1.0
  reward_floor: -15.0
  n_standardize: 200
