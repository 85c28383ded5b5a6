"""A prelude for subprocess scripts: make ``import torch`` (and mtt_export, thop) fail."""

BLOCK_TORCH = '''
import importlib.abc, sys

class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "mtt_export", "thop"):
            raise ImportError("blocked: " + name)
        return None

sys.meta_path.insert(0, Block())
'''
