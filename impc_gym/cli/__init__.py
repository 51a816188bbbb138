"""The command lines: argument parsing above the experiments (``impc-train``, ``impc-evaluate``, ``impc-tune``, ``impc-plot``)."""
