#!/usr/bin/env python
"""``python evaluate.py`` in a checkout: the ``impc-evaluate`` command (:mod:`impc_gym.cli.evaluate`)."""

import sys

from impc_gym.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
