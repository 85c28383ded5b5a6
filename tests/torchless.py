"""Run a script in a fresh interpreter where ``import torch`` (and mtt_export, thop) fails."""

from __future__ import annotations

import subprocess
import sys
import textwrap

BLOCK_TORCH = '''
import importlib.abc, sys

class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "mtt_export", "thop"):
            raise ImportError("blocked: " + name)
        return None

sys.meta_path.insert(0, Block())
'''

_CHECK = '''
assert not any(m.split(".")[0] in ("torch", "mtt_export") for m in sys.modules)
print("ok")
'''


def run_without_torch(body: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``body`` with torch blocked; it prints "ok" last only if torch never loaded."""
    script = BLOCK_TORCH + textwrap.dedent(body) + _CHECK
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=timeout)
