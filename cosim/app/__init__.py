"""The program: the `cosim` command line, running scenarios, sweeps, warming the compiled code.

Importing it (the CLI does, first) keeps BLAS single-threaded unless the user says
otherwise: our matrices are small (≤ a few hundred MAPs) and runs are single-core by
design; a multi-threaded BLAS only contends with other processes there (measured:
80×80 eigvalsh 0.45 ms single-threaded vs up to 6.6 ms with a busy second core). The
library floors below set nothing on import.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
