"""``python -m clcache.cli``: the ``clcache`` command."""
import sys

from . import main

sys.exit(main())
