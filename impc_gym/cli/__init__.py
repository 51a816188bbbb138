"""The command lines (``impc-train``, ``impc-plot``, ...): argparse in front of the experiments."""
