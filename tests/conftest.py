"""Test session settings: single-threaded BLAS (small matrices; see vorcal_link/cli.py)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MAVLINK20", "1")
