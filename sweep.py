"""``python sweep.py ...`` from a clone: the same command as the installed ``sb3-diffrew sweep``
(the code is :mod:`sb3_diffrew.cli.sweep`)."""

import sys

from sb3_diffrew.cli.sweep import main

if __name__ == "__main__":
    sys.exit(main())
