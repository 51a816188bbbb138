impc_gym/FlightTime-v0:
  grid: [0.5, 1.0, 1.5, 2.0, 2.4, 3.0, 4.0, 5.0, 7.0, 10.0]
  epsilon: 0.1
  decay: 0.995
