"""cosim: discrete-event co-simulation of MAVLink UAV access-point swarms over lossy radio."""

import os

# Our matrices are small (≤ a few hundred MAPs) and runs are single-core by design; a
# multi-threaded BLAS only contends with other processes there (measured: 80×80
# eigvalsh 0.45 ms single-threaded vs up to 6.6 ms with a busy second core). Users can
# still override this by setting the variable themselves.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
