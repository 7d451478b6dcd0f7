"""Uncertainty calculi and the pipeline that feeds them.

``METHODS`` maps a method name to its calculus class.  A calculus owns its
sensor models, its layers and how a footprint updates them; it knows
nothing of file formats.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping

__all__ = ["METHODS", "PRESETS"]


class _Methods(Mapping):
    """Method name -> calculus class, each calculus's module imported when first asked for (a
    bayes build does not import the other six)."""

    CLASSES = {
        "bayes": ("bayes", "Bayes"),
        "dempster": ("dempster", "Dempster"),
        "fuzzy": ("fuzzy", "Fuzzy"),
        "borenstein": ("borenstein", "Borenstein"),
        "moravec": ("moravec", "Moravec"),
        "muriel": ("muriel", "Muriel"),
        "tbf": ("tbf", "TBF"),
    }

    def __getitem__(self, name: str):
        module, cls = self.CLASSES[name]
        return getattr(importlib.import_module(f".{module}", __name__), cls)

    def __iter__(self) -> Iterator[str]:
        return iter(self.CLASSES)

    def __len__(self) -> int:
        return len(self.CLASSES)


METHODS = _Methods()
#: Parameter presets any calculus may define (``BuildOptions.preset``); absent: [Ivanjko09]'s values.
PRESETS = ("ribo-pinz",)
