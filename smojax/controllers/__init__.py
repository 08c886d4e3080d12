"""Controllers: each module has a gains PyTree, ``init`` and ``torque`` of one signature."""

from smojax.controllers import afc, nac, pd, smobc_joint, smobc_task

__all__ = ["smobc_joint", "smobc_task", "nac", "afc", "pd"]
