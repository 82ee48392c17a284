"""The test process loads numpy's OpenBLAS with the kernels the generator pins (simdata.blas): the tests that
generate in-process, as the fault-injection ones must (they patch the generator's functions and `os`), then make
the same bytes as spawned workers, on every CPU. pytest imports this before the test modules, which load numpy."""

from simdata.blas import pin_before_numpy

pin_before_numpy()
