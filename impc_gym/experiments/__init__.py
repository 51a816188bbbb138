"""The experiments: training runs and their folders, sweeps, evaluations, learning curves."""
