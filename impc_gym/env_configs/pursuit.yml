# Pursuit (docs/pursuit.md): manoeuvring targets known only by measurement (the "pursuit" sampler),
# flown by the fair protocol's cascade best fixed J_i ("tuned_impc": the tuned MPC with its tuned
# alpha and q_i), whose t_o an agent chooses. The landscape and agent study of the pursuit page.
#
#   python evaluate.py landscape --env-config pursuit --scenarios random:80 --seed 2026 --workers 2
#   python studies/agent_study.py --controller tuned --sampler pursuit --reward flight_time
scenario_sampler: pursuit
controller_settings:
  preset: tuned_impc
