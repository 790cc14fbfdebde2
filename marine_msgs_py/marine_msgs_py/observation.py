"""``marine_msgs_py.observation`` is :mod:`marineformer.contract.observation` (the core owns the message contract)."""

import sys

from marineformer.contract import observation as _impl

sys.modules[__name__] = _impl
