# The NMPC's pursuit config (pursuit_nmpc.yml) with the adaptive env's target-estimate rows
# (target_estimate), for the landscape's in-flight ceiling and agents that re-choose t_o.
#
#   python evaluate.py landscape --env-config pursuit_nmpc_in_flight --switch-at 1.0 --scenarios random:40 --t-o-step 0.5
scenario_sampler: pursuit
controller: nmpc
controller_settings:
  preset: tuned_impc
target_estimate: true
