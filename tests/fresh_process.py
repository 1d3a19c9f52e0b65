"""Run a test's check in a new interpreter: for what depends on the process's history
(which numba signatures earlier tests have already compiled or loaded)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


def run_in_fresh_process(module: str, function: str, timeout_s: float = 240.0) -> None:
    """Call ``module.function()`` (a module in tests/) in a new Python process; raise
    AssertionError with its output when it fails."""
    code = f"import sys; sys.path.insert(0, {str(TESTS)!r}); import {module}; {module}.{function}()"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=timeout_s,
    )  # fmt: skip
    assert proc.returncode == 0, f"{module}.{function} failed:\n{proc.stdout}{proc.stderr}"
