"""The plant: robots (Table 1), the model (H, C, g, FK, J), uncertainty and exogenous inputs,
the channel and sensor impairments, and the sliding-mode observers.

Nothing here knows about controllers, the step or files.
"""
