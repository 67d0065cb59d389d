"""Worked examples built on the public API only; each is a small package that also runs as a script.

- ``classify``: mesh classification with ``torchcotan.nn.DiffusionNetBlock`` on heat kernel
  signatures (``python -m torchcotan.examples.classify train|evaluate ...``).
"""
