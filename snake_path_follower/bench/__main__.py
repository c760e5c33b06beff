"""Run the benchmark suite: python -m snake_path_follower.bench [--quick] [--json]."""

import sys

from snake_path_follower.bench import main

sys.exit(main())
