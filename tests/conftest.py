"""Test-suite configuration.

Hypothesis runs derandomized by default (profile ``ci``): the same examples on every run, so CI
is reproducible and a red run can be rerun as it was. Random exploration is a separate choice:
``HYPOTHESIS_PROFILE=explore pytest`` draws new examples each run (and ``--hypothesis-seed N``
pins one); a failing case it finds belongs in the test as an explicit ``@example``.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
