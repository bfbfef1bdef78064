"""``python evaluate.py ...`` from a clone: the same command as the installed ``sb3-diffrew evaluate``
(the code is :mod:`sb3_diffrew.cli.evaluate`)."""

import sys

from sb3_diffrew.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
