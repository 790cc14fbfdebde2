"""``marine_msgs_py.errors`` is :mod:`marineformer.contract.errors` (the core owns the message contract)."""

import sys

from marineformer.contract import errors as _impl

sys.modules[__name__] = _impl
