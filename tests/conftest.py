"""Test-wide setting: the numba backend, compiled in the test process on first use (the
``auto`` default would run numpy in a process that starts before the kernels are cached);
``tests/test_warmup.py`` runs ``auto`` in child processes of its own. A backend given in the
environment is kept."""

import os

os.environ.setdefault("KILO_ENV_BACKEND", "numba")
