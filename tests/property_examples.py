"""How many examples the property tests (Hypothesis) draw: each test's own count times
JAXPTO_PROPERTY_SCALE (default 1).

Hypothesis draws new examples on every run, so a rare failing case can surface on any clean
clone. A run with a large scale looks for them first (README, Development):

    JAXPTO_PROPERTY_SCALE=25 .venv/bin/python -m pytest -q -n 2 -p no:cacheprovider \
        tests/test_geometry.py tests/test_safe.py ...
"""

import os

_SCALE = os.environ.get("JAXPTO_PROPERTY_SCALE", "1")
if not _SCALE.isdigit() or int(_SCALE) < 1:
    raise ValueError(f"JAXPTO_PROPERTY_SCALE must be a positive integer, got {_SCALE!r}")
SCALE = int(_SCALE)


def examples(n: int) -> int:
    """max_examples for a test whose own count is n."""
    return n * SCALE
