"""The experiments: training runs and their folders, sweeps, evaluations, studies and learning curves."""
