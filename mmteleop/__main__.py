"""``python -m mmteleop`` runs the command line."""

import sys

from mmteleop.cli import main

sys.exit(main())
