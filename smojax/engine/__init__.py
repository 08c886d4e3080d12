"""The simulator: parameter PyTrees and static configuration, the step, integrators,
metrics, the one run core (:func:`smojax.engine.simulate.compile`) and gradients.

Imports :mod:`smojax.physics` and :mod:`smojax.controllers`; never files, TOML or matplotlib.
"""
