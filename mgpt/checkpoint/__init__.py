"""Checkpoint folders on disk: where they are, what they must hold, and the one way to read them.

- `folders`: the layout of a checkpoint folder (COMPLETE marker, step-XXXXXXXX names) and finding
  the newest complete one;
- `digests`: the size and SHA-256 of every file, recorded in COMPLETE by the ranks that wrote the
  files, and checked before anything is read;
- `dcp`: writing, verifying and reading torch.distributed.checkpoint folders without executing
  code (atomic saves, a restricted unpickler for `.metadata`, weights-only loading of the rest);
- `torch_file`: weights-only `torch.load` of single files (trainer state, official checkpoints).

This package is the bottom layer: it imports torch and the standard library, nothing else of mgpt
except `mgpt.hashing`. The submodules are imported one by one (`from mgpt.checkpoint.folders
import ...`) so that finding a checkpoint does not import torch.distributed.
"""
