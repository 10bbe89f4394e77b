"""``python -m gpnoise.apps.cli``: the ``gpnoise`` command."""

import sys

from gpnoise.apps.cli import main

sys.exit(main())
