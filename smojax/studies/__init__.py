"""Studies built on the engine: sweep files, batch plans, the chunked executor, the results
store, reproduction of the paper, tuning jobs, robustness reports and plots.

Only :mod:`smojax.cli` (and the lazy helpers of :mod:`smojax`) import this layer.
"""
