"""``marine_msgs_py.topics`` is :mod:`marineformer.contract.topics` (the core owns the message contract)."""

import sys

from marineformer.contract import topics as _impl

sys.modules[__name__] = _impl
