"""What every test shares: the Hypothesis profile.

`make test` (and CI) fuzz with a fixed seed (profile ``ci``: derandomized, no example database),
so a failure in CI is the same failure on any machine, replayed by running the test again.
``HYPOTHESIS_PROFILE=dev`` draws new inputs on every run and keeps the failing ones in
``.hypothesis/`` (exploring locally: ``make fuzz`` uses it).
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("dev", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
