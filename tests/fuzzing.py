"""How deep the Hypothesis fuzzers go: ``examples(n)`` is ``n`` scaled by ``MQ_FUZZ_SCALE``.

`make test` runs them at MQ_FUZZ_SCALE=0.25 (CI must stay under 20 minutes on 2 cores); `make fuzz`
runs every fuzzer at full depth (1.0), the depth at which each was written.
"""

from __future__ import annotations

import os


def examples(n: int) -> int:
    try:
        scale = float(os.environ.get("MQ_FUZZ_SCALE", "1"))
    except ValueError:
        raise ValueError(f"MQ_FUZZ_SCALE must be a number, got {os.environ['MQ_FUZZ_SCALE']!r}") from None
    return max(50, int(n * scale))
