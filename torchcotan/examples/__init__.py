"""Worked examples built on the public API; each is a module that also runs as a script.

- ``classify``: mesh classification with ``LearnedDiffusion`` blocks on heat kernel signatures
  (``python -m torchcotan.examples.classify train|evaluate ...``).
"""
