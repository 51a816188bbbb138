# Normal-gamma prior on each arm's return (s): mean mu0, pseudo-count kappa0, precision shape/rate.
impc_gym/FlightTime-v0:
  grid: [0.5, 1.0, 1.5, 2.0, 2.4, 3.0, 4.0, 5.0, 7.0, 10.0]
  mu0: -5.0
  kappa0: 0.001
  alpha0: 1.0
  beta0: 1.0
