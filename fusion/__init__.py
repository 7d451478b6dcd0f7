"""Uncertainty calculi and the pipeline that feeds them.

``METHODS`` maps a method name to its calculus class.  A calculus owns its
sensor models, its layers and how a footprint updates them; it knows
nothing of file formats.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, MutableMapping

__all__ = ["METHODS", "PRESETS"]


class _Methods(MutableMapping):
    """Method name -> calculus class, each calculus's module imported when first asked for (a
    bayes build does not import the other six).  A calculus can be added or replaced as in a dict."""

    def __init__(self, where: dict[str, tuple[str, str]]):
        self._classes: dict[str, object] = dict(where)  # a class, or (module, class name) not imported yet

    def __getitem__(self, name: str):
        found = self._classes[name]
        if isinstance(found, tuple):
            module, cls = found
            found = self._classes[name] = getattr(importlib.import_module(f".{module}", __name__), cls)
        return found

    def __setitem__(self, name: str, calculus) -> None:
        self._classes[name] = calculus

    def __delitem__(self, name: str) -> None:
        del self._classes[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._classes)

    def __len__(self) -> int:
        return len(self._classes)


METHODS = _Methods(
    {
        "bayes": ("bayes", "Bayes"),
        "dempster": ("dempster", "Dempster"),
        "fuzzy": ("fuzzy", "Fuzzy"),
        "borenstein": ("borenstein", "Borenstein"),
        "moravec": ("moravec", "Moravec"),
        "muriel": ("muriel", "Muriel"),
        "tbf": ("tbf", "TBF"),
    }
)
#: Parameter presets any calculus may define (``BuildOptions.preset``); absent: [Ivanjko09]'s values.
PRESETS = ("ribo-pinz",)
