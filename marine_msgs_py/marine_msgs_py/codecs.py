"""``marine_msgs_py.codecs`` is :mod:`marineformer.contract.codecs` (the core owns the message contract)."""

import sys

from marineformer.contract import codecs as _impl

sys.modules[__name__] = _impl
