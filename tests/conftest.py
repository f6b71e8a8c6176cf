"""Test-suite set-up: a compile cache of the suite's own, a non-interactive matplotlib back end.

The compiled solver code goes to ``<repo>/.kitempfc_cache/tests`` (ignored by git) unless
``KITEMPFC_CACHE_DIR`` is set, so the suite never writes to the user's cache and a second
run reuses what the first one built. It builds at ``-O0`` unless ``KITEMPFC_OPT`` is set: a cold
suite spends most of its time in the C compiler, and ``-O0`` builds about twice as fast with the
same numbers (solve times in tests are not benchmarks; ``kitempfc bench`` builds as users do).
"""

import os
from pathlib import Path

os.environ.setdefault("KITEMPFC_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".kitempfc_cache" / "tests"))
os.environ.setdefault("KITEMPFC_OPT", "-O0")
os.environ.setdefault("MPLBACKEND", "Agg")
