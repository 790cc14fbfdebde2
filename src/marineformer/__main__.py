"""``python -m marineformer``: the same as the ``marineformer`` command."""

from marineformer.cli import main

raise SystemExit(main())
