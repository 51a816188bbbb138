# Pursuit (docs/pursuit.md) flown by the fair protocol's NMPC best fixed J_i ("tuned_impc" of the
# NMPC): manoeuvring targets known only by measurement (the "pursuit" sampler).
#
#   python evaluate.py landscape --env-config pursuit_nmpc --scenarios random:40 --t-o-step 0.5 --seed 2026
scenario_sampler: pursuit
controller: nmpc
controller_settings:
  preset: tuned_impc
