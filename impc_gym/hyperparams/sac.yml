impc_gym/FlightTime-v0:
  learning_starts: 50
  batch_size: 64
  learning_rate: 0.0003
impc_gym/FlightTimeAdaptive-v0:
  learning_starts: 200
  batch_size: 64
  gamma: 1.0
