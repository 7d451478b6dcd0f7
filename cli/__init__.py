"""The ``certgrid`` command line.

OpenBLAS, which numpy loads, starts a thread per core when numpy is imported, some 45 ms of CPU
before the command has done anything; certgrid's work is elementwise and runs in parallel by
processes (``--jobs``, ``--parts``), so the command asks for one BLAS thread unless the
environment says otherwise.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
