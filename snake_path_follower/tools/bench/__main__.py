"""Run the benchmark suite: python -m snake_path_follower.tools.bench [--quick] [--json]."""

import sys

from snake_path_follower.tools.bench import main

sys.exit(main())
