"""Run the kilo_env benchmarks: ``python benchmarks/bench.py [--quick] [--json PATH] ...``.

The same as ``kilo-env bench`` (see :mod:`kilo_env.bench` for the rows and the targets).
"""

from __future__ import annotations

import sys

from kilo_env.bench import main

if __name__ == "__main__":
    sys.exit(main())
