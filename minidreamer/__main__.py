"""``python -m minidreamer ...``: the command line (``minidreamer.cli``).

Introduced in: notebooks/03_dreamer.ipynb
"""

import sys

from minidreamer.cli.main import run

if __name__ == "__main__":
    sys.exit(run())
