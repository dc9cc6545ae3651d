"""``python -m training.evaluate``: the same as ``usv-eval``."""

import sys

from training.evaluate.cli import main

sys.exit(main())
