"""Uncertainty calculi and the pipeline that feeds them.

``METHODS`` maps a method name to its calculus class.  A calculus owns its
sensor models, its layers and how a footprint updates them; it knows
nothing of file formats.
"""
from __future__ import annotations

from .bayes import Bayes

__all__ = ["METHODS"]

METHODS = {cls.name: cls for cls in (Bayes,)}
