"""The model the rest of the package builds on: the quadrotor plant, the target scenarios and what a
controller knows of them, the rewards, the random streams, and the compile engine of CasADi functions."""
