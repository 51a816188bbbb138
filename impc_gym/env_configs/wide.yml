# Chases whose length varies widely (ScenarioSampler.preset("wide")): starts 0.5-15 m from the target,
# a quarter of the targets static and lines of 0-7 m/s, 12-s flights. The landscape study's second
# sampler (README, "Learning t_o"); `evaluate.py --sampler wide` selects it on top of any env config.
#
#   python evaluate.py landscape --env-config wide --scenarios random:80 --seed 2026 --workers 2
scenario_sampler: wide
