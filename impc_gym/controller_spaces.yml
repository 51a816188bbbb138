# The controller tuning protocol of `impc-tune` (impc_gym.experiments.tuning.tuning): every controller below is tuned with
# the same objective, on the same tuning scenarios, with the same number of closed-loop flights.
#
# Each entry is one controller of the protocol:
#   controller: its make_controller name (lqr, mpc, impc, nmpc, nmpc-impc)
#   settings:   its settings dataclass: cascade (MPCSettings) or nmpc (NMPCSettings)
#   base:       the preset whose values the searched fields change (and trial 0 of the study)
#   compile:    compile each trial's CasADi functions to C (false: CasADi's virtual machine, identical
#               numbers, for searches whose every trial has a new compiled structure, where a compile
#               costs more than the trial's flights)
#   agreement:  the chosen trial's fast solver must agree with IPOPT to 1e-4 u_max (the cascade's
#               benchmark target), checked on the best trials in order
#   space:      {field: {type: float|int|categorical, low, high, log | choices, why}}: each range fixed
#               before any search, with its reason; the fields not listed keep the base's values.
#   fixed:      (optional) {field: {value, why}}: set on the base for every trial and in the preset.
# Adding a controller is one entry here (plus its settings dataclass, if it is a new one).

lqr:
  controller: lqr
  settings: cascade
  base: damped
  compile: true
  agreement: false
  space:
    q: {type: float, low: 0.5, high: 2.0, log: true,
        why: "position and altitude weight (and the angles'); only its ratios to r and attitude_r shape the gains, so a factor 2 either side suffices"}
    velocity_weight: {type: float, low: 0.005, high: 1.0, log: true,
                      why: "velocity weight, a decade below the MPC's 0.05 to the position weight itself (a critically damped approach)"}
    r: {type: float, low: 0.002, high: 0.5, log: true,
        why: "input weight of the position and altitude laws, a decade either side of the MPC's 0.02 and the paper's 0.1"}
    attitude_r: {type: float, low: 0.01, high: 1.0, log: true,
                 why: "input weight of the attitude laws (the attitude weight relative to q), a decade either side of the paper's 0.1"}
    yaw_weight: {type: float, low: 0.3, high: 3.0, log: true,
                 why: "the yaw angle's weight against roll and pitch, from the paper_literal 0.3 to 3"}
    max_tilt: {type: float, low: 0.6, high: 1.05, log: false,
               why: "tilt cone, rad: the rotors hold the weight up to 1.07 rad at the sampler's heaviest mass (1.2), with thrust-to-weight 2.5"}

mpc:
  controller: mpc
  settings: cascade
  base: damped
  compile: false
  agreement: true
  fixed:
    outer_iterations: {value: 50, why: "the space's wider cones and lighter yaw weights make hard steps need more Gauss-Newton iterations than damped's 20 (benchmarks/bench.py's paper flight: a solve stopped at 20 strayed 2.9e-3 u_max from IPOPT); a solve stops at step_tol, so a cap that is not reached costs nothing"}
  space:
    velocity_weight: {type: float, low: 0.01, high: 0.3, log: true,
                      why: "velocity weight, round 2's grid (0.02-0.15) widened by a factor 2 at both ends"}
    r: {type: float, low: 0.005, high: 0.2, log: true,
        why: "input weight of the position and altitude MPCs, round 2's grid (0.02-0.1) widened by a factor 2-4"}
    horizon: {type: categorical, choices: [18, 24, 30],
              why: "prediction steps of 0.05 s: the paper's 18 to 30 (1.5 s); longer horizons cost this package's speed"}
    control_horizon: {type: int, low: 1, high: 8, log: false,
                      why: "free moves, the paper's 1 to 8; more cost a solve's speed and did not settle sooner (round 7)"}
    max_tilt: {type: float, low: 0.6, high: 1.05, log: false,
               why: "tilt cone, rad: the altitude MPC holds the weight, which the rotors can up to 1.07 rad at the sampler's heaviest mass"}
    yaw_weight: {type: float, low: 0.3, high: 3.0, log: true,
                 why: "the attitude MPC's yaw weight, from the paper_literal 0.3 to 3"}

nmpc:
  controller: nmpc
  settings: nmpc
  base: default
  compile: true
  agreement: false
  space:
    velocity_weight: {type: float, low: 0.005, high: 0.5, log: true,
                      why: "velocity weight, a decade either side of the default 0.05"}
    tilt_weight: {type: float, low: 0.01, high: 1.0, log: true,
                  why: "roll and pitch against the feed-forward tilt, a decade either side of the default 0.1"}
    yaw_weight: {type: float, low: 0.1, high: 3.0, log: true,
                 why: "the yaw angle's weight, a factor 3 below the default 0.3 to the cascade's range top"}
    r: {type: float, low: 0.001, high: 0.1, log: true,
        why: "each rotor input's deviation from the feed-forward input, a decade either side of the default 0.01"}
    input_change_weight: {type: float, low: 0.01, high: 1.0, log: true,
                          why: "input increments between stages, a decade either side of the default 0.1"}
    max_tilt: {type: float, low: 0.7, high: 1.3, log: false,
               why: "tilt beyond which the cone penalty acts, rad: the full model may trade altitude for tilt; 1.3 keeps 0.27 rad from the Euler angles' singularity"}

impc:
  controller: impc
  settings: cascade
  base: tuned
  compile: true
  agreement: true
  space:
    t_o: {type: float, low: 0.5, high: 10.0, log: false,
          why: "the envs' t_o range, so the best fixed J_i and a learned t_o choose from one set"}
    alpha: {type: float, low: 0.1, high: 2.0, log: true,
            why: "the schedule action's range: the paper's 0.5 a factor 5 down and 4 up"}
    q_i: {type: float, low: 0.1, high: 10.0, log: true,
          why: "the schedule action's range: a decade either side of the default 1"}

nmpc-impc:
  controller: nmpc-impc
  settings: nmpc
  base: tuned
  compile: true
  agreement: false
  space:
    t_o: {type: float, low: 0.5, high: 10.0, log: false,
          why: "the envs' t_o range, so the best fixed J_i and a learned t_o choose from one set"}
    alpha: {type: float, low: 0.1, high: 2.0, log: true,
            why: "the schedule action's range: the paper's 0.5 a factor 5 down and 4 up"}
    q_i: {type: float, low: 0.1, high: 10.0, log: true,
          why: "the schedule action's range: a decade either side of the default 1"}
