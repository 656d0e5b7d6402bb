"""The literate demos run (quick variants) and check themselves."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import ROOT, cli_env


@pytest.mark.skip_in_parallel
def test_foundation_checks_demo():
    proc = subprocess.run([sys.executable, str(ROOT / "demos" / "foundation_checks.py"),
                           "--quick"], capture_output=True, text=True, env=cli_env())
    assert proc.returncode == 0, proc.stderr
    assert "| muscle | 1.3 |" in proc.stdout
    assert "worst stretch error" in proc.stdout
