"""``python -m sb3_diffrew COMMAND ...``: the same as the installed ``sb3-diffrew`` command."""

import sys

from sb3_diffrew.cli import main

sys.exit(main())
