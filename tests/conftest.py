"""Test-suite set-up: a compile cache of the suite's own, a non-interactive matplotlib back end.

The compiled solver code goes to ``<repo>/.kitempfc_cache/tests`` (ignored by git) unless
``KITEMPFC_CACHE_DIR`` is set, so the suite never writes to the user's cache and a second
run reuses what the first one built.
"""

import os
from pathlib import Path

os.environ.setdefault("KITEMPFC_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".kitempfc_cache" / "tests"))
os.environ.setdefault("MPLBACKEND", "Agg")
