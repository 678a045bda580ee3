"""One BLAS thread per process, set before numpy loads (imported first by each package's ``__init__``).

The controllers and estimators work on matrices of a few dozen elements, where OpenBLAS's thread pool costs
more than it saves; on this project's 2-core machines the pool's threads of the three processes (and of a
Monte Carlo's workers) fight for the cores: measured, an in-process 150 s mission with the product's law took
1.1 to 2.1 s with the default pool and 0.69 s with one thread. A value the user set is kept.
"""

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
