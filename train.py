#!/usr/bin/env python
"""``python train.py`` in a checkout: the ``impc-train`` command (:mod:`impc_gym.cli.train`)."""

import sys

from impc_gym.cli.train import cli

if __name__ == "__main__":
    sys.exit(cli())
