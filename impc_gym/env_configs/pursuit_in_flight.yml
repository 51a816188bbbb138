# The pursuit config (pursuit.yml) as the adaptive env sees it: FlightTimeAdaptive-v0's observation
# gains the target's acceleration as the controller estimates it and the knowledge flag
# (target_estimate), for agents that re-choose t_o and the landscape's in-flight ceiling.
#
#   python evaluate.py landscape --env-config pursuit_in_flight --switch-at 1.0 --scenarios random:80 --seed 2026
scenario_sampler: pursuit
controller_settings:
  preset: tuned_impc
target_estimate: true
