"""What every test folder shares: the folders of the test helper modules, put on sys.path here, by name.

The helpers are plain modules next to the tests that use them, imported by their module name:
    tests/integration/  swarm_helpers.py (start a swarm, read its CSVs), monitor_helpers.py, netns.py, and the
                        security/ package (hostile Zenoh peers, certificates)
    tests/unit/         message_samples.py (one sample of every wire message, raw-payload builders)
They are found because this file names their folders, not because pytest happens to put the folder of the test
file being imported on sys.path (it does not under ``--import-mode=importlib``).
"""
from __future__ import annotations

import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
HELPER_FOLDERS = (TESTS / "integration", TESTS / "unit")

for folder in (ROOT, *HELPER_FOLDERS):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
