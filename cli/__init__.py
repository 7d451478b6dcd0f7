"""The ``certgrid`` command line.  OpenBLAS, which numpy loads, starts a thread per core (some 45 ms
of CPU); certgrid's work runs in parallel by processes (``--jobs``, ``--parts``), so the command asks
for one BLAS thread unless the environment says otherwise."""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def run():  # console script entry point
    """:func:`certgrid.cli.main.main`, imported here: a Ctrl-C while the command loads exits 130 too."""
    try:
        from .main import main as command
    except KeyboardInterrupt:
        print("certgrid: interrupted by SIGINT while starting; nothing was written", file=sys.stderr)
        raise SystemExit(130) from None
    command()
