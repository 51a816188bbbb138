# The full-state NMPC's IMPC (make_controller("nmpc-impc"), NMPCSettings defaults) in place of the
# paper's cascade: the agent chooses t_o of one 12-state problem over the rotor inputs.
#
#   python train.py --agent linucb --env-config nmpc --steps 2000
#   python evaluate.py landscape --env-config nmpc --scenarios random:80 --seed 2026 --workers 2
controller: nmpc
