"""``python -m flexjax``: the flexjax command."""

import sys

from flexjax.cli.main import main

sys.exit(main())
