#!/usr/bin/env python
"""``python tune.py`` in a checkout: the ``impc-tune`` command (:mod:`impc_gym.cli.tune`)."""

import sys

from impc_gym.cli.tune import cli

if __name__ == "__main__":
    sys.exit(cli())
