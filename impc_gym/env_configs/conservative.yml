# A conservative MPC and a 5-cm reach: the regime in which the IMPC term has a lever, on the paper's
# cascade read literally (the "paper_literal" preset, on which it was measured).
#
# With the paper's R = 0.1 the cascade already acts as hard as its bounds allow, so J_i changes most
# flights by hundredths of a second and the best t_o does not depend on the scenario (README,
# "Learning t_o"). With an input weight 100x the paper's, the standard MPC is slow and J_i's early
# push matters: t_o changes flights by seconds, the best t_o spreads over the whole grid and too large
# a t_o makes the position loop swing with growing amplitude (J_i scales the stage weights, not the
# terminal one). The 5-cm tolerance keeps 90 % of flights reaching at small t_o (at 1 cm, a third of
# them would not). Measured (README): no agent, and no full-information fit, beats the best fixed t_o.
#
#   python train.py --agent linucb --env-config env_configs/conservative.yml --steps 3000
#   python evaluate.py policies --policy runs/NAME --scenarios random:200 --seed 2026   # reads this from the run
scenario_sampler:
  tolerance: 0.05
controller_settings:
  preset: paper_literal
  r: 10.0
  attitude_r: 10.0  # all three MPCs, as measured
