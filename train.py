"""``python train.py ...`` from a clone: the same command as the installed ``sb3-diffrew train``
(the code is :mod:`sb3_diffrew.cli.train`)."""

import sys

from sb3_diffrew.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
