"""The command lines: argument parsing above the experiments."""
