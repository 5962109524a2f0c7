"""``python -m vista_core.replay.native``: build the compiled replay loop now (setup-env does)."""

import sys

from vista_core.replay import native

try:
    print(f"compiled replay loop: {native.build()}")
except (OSError, RuntimeError) as e:  # no compiler: the Python loop runs; not an error for the set-up
    print(f"compiled replay loop not built ({e}); the Python loop will run", file=sys.stderr)
