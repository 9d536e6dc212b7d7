"""Built-in policies. Config dataclasses live here (torch-free); models import torch lazily."""

from __future__ import annotations

from vln import hookimpl


@hookimpl
def register_policies(register):
    # --- VLN-CE policies (seq2seq, cma, stop, random, oracle) ---
    # --- blocks world (misra) ---
    pass
