"""``python -m jaxvvo.cli``: the ``jaxvvo`` program without its console script."""

import sys

from jaxvvo.cli import main

sys.exit(main())
