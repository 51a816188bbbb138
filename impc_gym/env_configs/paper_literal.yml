# The paper's cascade read literally (the controller of the first agent studies): position and
# altitude MPCs with N_u = 1, no velocity weight, the commanded tilt taken as realised at once, a
# lumped force estimate only. The default controller is the "damped" preset (impc_gym/controllers/cascade/settings.py).
#
#   python evaluate.py policies --scenarios random:200 --seed 2026 --env-config env_configs/paper_literal.yml
controller_settings:
  preset: paper_literal
