"""benchmarks: speed figures and (later) the paper's tables on the synthetic benchmark."""
