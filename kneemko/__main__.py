"""``python -m kneemko``: the same as the ``kneemko`` console script."""

import sys

from kneemko.cli import main

sys.exit(main())
