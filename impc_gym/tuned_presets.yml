# The controller tuning protocol's presets (impc_gym.controllers.tuned_presets): written by impc-tune
# (each study's preset.yml), one entry per study, with the command that regenerates it.
cascade: {}
nmpc: {}
