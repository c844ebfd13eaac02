"""``python -m balancer_daemon``: the ``balancer`` command."""

import sys

from .cli import main

sys.exit(main())
