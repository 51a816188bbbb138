# The controller tuning protocol's presets (impc_gym.controllers.tuned_presets): each entry is the
# preset.yml that `impc-tune` wrote for one study, unchanged; its study.command regenerates it.
cascade:
  tuned_lqr:
    base: damped
    fields:
      q: 0.758454202289267
      velocity_weight: 0.0372678483268878
      r: 0.056786894306179274
      attitude_r: 0.022182833114645306
      yaw_weight: 1.7192414150567106
      max_tilt: 0.9866671282054161
    study:
      command: impc-tune --controller lqr --trials 40 --scenarios random:20 --validation 1000 --seed 0 --out runs/tune-lqr
      trials: 40
      scenarios: 20
      flights: 800
      objective: 2.183
      base_objective: 3.6125
  tuned:
    base: damped
    fields:
      outer_iterations: 50
      velocity_weight: 0.045386583874293944
      r: 0.009807356469179294
      horizon: 30
      control_horizon: 6
      max_tilt: 1.0060898829168734
      yaw_weight: 0.5890790001355776
    study:
      command: impc-tune --controller mpc --trials 40 --scenarios random:20 --validation 1000 --seed 0 --out runs/tune-mpc
      trials: 40
      scenarios: 20
      flights: 800
      objective: 2.1445
      base_objective: 2.286
  tuned_impc:
    base: tuned
    fields:
      t_o: 0.5366444109983246
      alpha: 0.22913581864872176
      q_i: 0.9430388296918821
    study:
      command: impc-tune --controller impc --trials 40 --scenarios random:20 --validation 1000 --seed 0 --out runs/tune-impc
      trials: 40
      scenarios: 20
      flights: 800
      objective: 2.137
      base_objective: 2.191
nmpc:
  tuned:
    base: default
    fields:
      velocity_weight: 0.043840607894727164
      tilt_weight: 0.19043362376320297
      yaw_weight: 0.24352933612490818
      r: 0.003951557925632434
      input_change_weight: 0.024343080885214318
      max_tilt: 1.292241947817033
    study:
      command: impc-tune --controller nmpc --trials 40 --scenarios random:20 --validation 1000 --seed 0 --out runs/tune-nmpc
      trials: 40
      scenarios: 20
      flights: 800
      objective: 1.5755
      base_objective: 2.551
  tuned_impc:
    base: tuned
    fields:
      t_o: 9.025171655914649
      alpha: 0.17468771821783927
      q_i: 0.3067607083700514
    study:
      command: impc-tune --controller nmpc-impc --trials 40 --scenarios random:20 --validation 1000 --seed 0 --out runs/tune-nmpc-impc
      trials: 40
      scenarios: 20
      flights: 800
      objective: 1.4785
      base_objective: 1.4865
