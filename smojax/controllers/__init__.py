"""Controllers: one protocol (:mod:`.protocol`), one registry, one module per built-in.

Each built-in module defines its gains (with their rules), ``init``, ``torque`` and a
``CONTROLLER`` record; the lines below register them. A controller from outside the
package registers itself the same way with :func:`smojax.register_controller`
(docs/extending.md).
"""

from smojax.controllers import afc, nac, pd, smobc_joint, smobc_task
from smojax.controllers.protocol import (
    ComponentLaw,
    Context,
    Controller,
    Measurements,
    Side,
    View,
    controllers,
    get_controller,
    register_controller,
    registered,
)

register_controller(smobc_joint.CONTROLLER)
register_controller(smobc_task.CONTROLLER)
register_controller(nac.CONTROLLER)
register_controller(afc.CONTROLLER)
register_controller(pd.CONTROLLER)

__all__ = [
    "ComponentLaw",
    "Side",
    "View",
    "Context",
    "Controller",
    "Measurements",
    "controllers",
    "get_controller",
    "register_controller",
    "registered",
    "smobc_joint",
    "smobc_task",
    "nac",
    "afc",
    "pd",
]
