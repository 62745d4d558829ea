"""``python -m gmmkvs_ros.cli``: the ``gmmkvs`` command without its console script."""
import sys

from gmmkvs_ros.cli import main

sys.exit(main())
