"""``python -m g3t_ros.cli``: the ``g3t`` command."""
import sys

from g3t_ros.cli import main

sys.exit(main())
