#!/usr/bin/env python
"""``python train.py`` in a checkout: the ``impc-train`` command (:mod:`impc_gym.train`)."""

import sys

from impc_gym.train import cli

if __name__ == "__main__":
    sys.exit(cli())
