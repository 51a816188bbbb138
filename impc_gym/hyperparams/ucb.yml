# UCB1 on the t_o grid (rewards mapped to [0, 1] by the range seen so far). Keyed by env id (rl-zoo3 style).
impc_gym/FlightTime-v0:
  grid: [0.5, 1.0, 1.5, 2.0, 2.4, 3.0, 4.0, 5.0, 7.0, 10.0]
  c: 0.5
impc_gym/FlightTimeAdaptive-v0:
  grid: [0.5, 1.0, 1.5, 2.0, 2.4, 3.0, 4.0, 5.0, 7.0, 10.0]
  c: 0.5
