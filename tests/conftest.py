"""Test-suite settings: property-based tests draw the same examples on every run.

CI must not turn red by the luck of a draw, so the default hypothesis profile is
derandomized; ``HYPOTHESIS_PROFILE=explore pytest tests/test_fuzz.py`` draws new
examples (and a failure found that way becomes an ``@example`` of its test).
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
