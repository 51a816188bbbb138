"""The experiments: what is flown, measured and written for the evaluation, the studies and training."""
