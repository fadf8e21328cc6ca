"""The command line: one module per stage, found by :mod:`stages.cli`.

Importing the package pins OpenBLAS to one thread (unless the environment says otherwise),
before numpy loads it: a multi-threaded matrix product splits its sums by the thread count, so
an artefact's bytes would depend on the machine's cores. The stages' heavy loops are numba's,
which keep their own threads."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
