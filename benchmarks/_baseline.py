"""Run a benchmark's measurement against the package as it was at an earlier commit.

The package at ``rev`` is exported with ``git archive`` into a temporary directory
and the calling script is run there in its own process (``PYTHONPATH`` first, so
that version is imported); its last line of output is JSON.
"""

import json
import os
import subprocess
import sys
import tempfile


def export(rev, into):
    """Extract the package at commit ``rev`` under the directory ``into`` (for PYTHONPATH);
    False without this git checkout."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    archive = subprocess.run(["git", "-C", root, "archive", rev, "jaxtrack"],
                             capture_output=True)
    if archive.returncode != 0:
        return False
    os.makedirs(into, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", into], input=archive.stdout, check=True)
    return True


def run_at(rev, script, args, env=None):
    """``script``'s JSON result under the package at ``rev`` (None without this git checkout)."""
    with tempfile.TemporaryDirectory() as tmp:
        if not export(rev, tmp):
            return None
        out = subprocess.run([sys.executable, os.path.abspath(script), *args], cwd=tmp,
                             env=dict(os.environ if env is None else env, PYTHONPATH=tmp),
                             capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])
